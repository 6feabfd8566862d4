"""The original VGGT (VGGT-1B) in our own code: DINOv2 ViT-L/14 encoder with registers, 24 alternating frame /
global blocks with 2D RoPE, the iteratively refined camera head, and DPT depth and point heads.

Input ``[S, 3, H, W]`` or ``[B, S, 3, H, W]`` RGB in [0, 1], H and W multiples of 14 (width 518 as trained).
Outputs: ``pose_enc`` ``[B, S, 9]`` (last refinement), ``pose_enc_list`` (every refinement), ``depth``
``[B, S, H, W, 1]``, ``depth_conf`` ``[B, S, H, W]``, ``world_points`` ``[B, S, H, W, 3]`` (frame 0's
camera coordinates), ``world_points_conf``. State-dict keys follow ``facebook/VGGT-1B``'s ``model.pt``; the
track head's keys are accepted and ignored on load (it is not built).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from annotate.trainer.model.aggregator import IMAGENET_MEAN, IMAGENET_STD, special_tokens
from annotate.trainer.model.checkpoint import read_state_dict, strict_load
from annotate.trainer.model.dpt_head import DPTHead
from annotate.trainer.model.layers import Block, Mlp
from annotate.trainer.model.rope import GridRope2D, HalvesSinCos


@dataclass(frozen=True)
class VGGTConfig:
    """Sizes of a VGGT model; the defaults are VGGT-1B's."""

    embed_dim: int = 1024
    """Token width C of the encoder and the aggregator."""
    depth: int = 24
    """Alternating frame / global blocks."""
    num_heads: int = 16
    """Attention heads of the aggregator."""
    num_register_tokens: int = 4
    """Registers per frame (the aggregator's and the encoder's)."""
    encoder_depth: int = 24
    """DINOv2 blocks."""
    encoder_heads: int = 16
    """DINOv2 attention heads."""
    patch_size: int = 14
    """Square patch side in pixels."""
    img_size: int = 518
    """Image side the encoder's absolute position embedding was made for (37 x 37 patches)."""
    camera_iterations: int = 4
    """Refinement passes of the camera head."""
    dpt_features: int = 256
    """Channels of the DPT fusion."""
    dpt_out_channels: tuple[int, int, int, int] = (256, 512, 1024, 1024)
    """Projection channels of the four tapped layers."""
    dpt_layers: tuple[int, int, int, int] = (4, 11, 17, 23)
    """Aggregator layers the DPT heads read."""


class Dinov2Encoder(nn.Module):
    """DINOv2 ViT with registers: ``[B, 3, H, W]`` -> final-norm patch tokens ``[B, h*w, C]``.

    The absolute position embedding (made for ``img_size``) is resized bicubically with antialiasing to
    the patch grid. Keys: ``cls_token``, ``pos_embed``, ``register_tokens``, ``mask_token``,
    ``patch_embed.proj``, ``blocks.N``, ``norm``.
    """

    def __init__(self, cfg: VGGTConfig) -> None:
        super().__init__()
        c, side = cfg.embed_dim, cfg.img_size // cfg.patch_size
        self.patch_size = cfg.patch_size
        self.cls_token = nn.Parameter(torch.zeros(1, 1, c))
        self.pos_embed = nn.Parameter(torch.zeros(1, side * side + 1, c))
        self.register_tokens = nn.Parameter(torch.zeros(1, cfg.num_register_tokens, c))
        self.mask_token = nn.Parameter(torch.zeros(1, c))
        self.patch_embed = nn.Module()
        self.patch_embed.proj = nn.Conv2d(3, c, kernel_size=cfg.patch_size, stride=cfg.patch_size)
        self.blocks = nn.ModuleList(
            Block(c, cfg.encoder_heads, layerscale=1.0, norm_eps=1e-6) for _ in range(cfg.encoder_depth)
        )
        self.norm = nn.LayerNorm(c, eps=1e-6)
        self.n_prefix = 1 + cfg.num_register_tokens

    def position_embedding(self, h: int, w: int) -> Tensor:
        """``[1, 1 + h*w, C]``: the cls position, then the patch positions resized to ``h x w``."""
        n = self.pos_embed.shape[1] - 1
        side = math.isqrt(n)
        pos = self.pos_embed.float()
        if (h, w) == (side, side):
            return pos
        grid = pos[:, 1:].reshape(1, side, side, -1).permute(0, 3, 1, 2)
        grid = F.interpolate(grid, size=(h, w), mode="bicubic", antialias=True)
        return torch.cat([pos[:, :1], grid.permute(0, 2, 3, 1).reshape(1, h * w, -1)], dim=1)

    def forward(self, images: Tensor) -> Tensor:
        x = self.patch_embed.proj(images)
        b, _, h, w = x.shape
        x = torch.cat([self.cls_token.expand(b, -1, -1), x.flatten(2).transpose(1, 2)], dim=1)
        x = x + self.position_embedding(h, w).to(x.dtype)
        x = torch.cat([x[:, :1], self.register_tokens.expand(b, -1, -1), x[:, 1:]], dim=1)
        for block in self.blocks:
            x = block(x)
        return self.norm(x)[:, self.n_prefix :]


class VGGTAggregator(nn.Module):
    """Per frame ``[camera (1), registers (4), patches]``; frame blocks then global blocks, RoPE in both.

    Returns per layer ``cat(frame_out, global_out)`` ``[B, S, P, 2C]`` (all layers are kept).
    """

    def __init__(self, cfg: VGGTConfig) -> None:
        super().__init__()
        c = cfg.embed_dim
        self.patch_size = cfg.patch_size
        self.patch_start = 1 + cfg.num_register_tokens
        self.patch_embed = Dinov2Encoder(cfg)
        self.rope = GridRope2D(c // cfg.num_heads)

        def block() -> Block:
            return Block(c, cfg.num_heads, qk_norm=True, layerscale=0.01)

        self.frame_blocks = nn.ModuleList(block() for _ in range(cfg.depth))
        self.global_blocks = nn.ModuleList(block() for _ in range(cfg.depth))
        self.camera_token = nn.Parameter(torch.randn(1, 2, 1, c) * 1e-6)
        self.register_token = nn.Parameter(torch.randn(1, 2, cfg.num_register_tokens, c) * 1e-6)
        self.register_buffer("_resnet_mean", torch.tensor(IMAGENET_MEAN).view(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("_resnet_std", torch.tensor(IMAGENET_STD).view(1, 1, 3, 1, 1), persistent=False)

    def forward(self, images: Tensor) -> list[Tensor]:
        b, s, ch, h, w = images.shape
        if ch != 3:
            raise ValueError(f"expected RGB frames [B, S, 3, H, W], got {tuple(images.shape)}")
        if h % self.patch_size or w % self.patch_size:
            raise ValueError(f"frame size {h}x{w} is not a multiple of the patch size {self.patch_size}")
        x = ((images - self._resnet_mean) / self._resnet_std).reshape(b * s, 3, h, w)
        patches = self.patch_embed(x)
        x = torch.cat([special_tokens(self.camera_token, b, s), special_tokens(self.register_token, b, s), patches], 1)
        p, c = x.shape[1:]
        rope: HalvesSinCos = self.rope(h // self.patch_size, w // self.patch_size, self.patch_start, x.device)
        rope_global = rope.tile(s)
        outputs = []
        for frame_block, global_block in zip(self.frame_blocks, self.global_blocks, strict=True):
            frame = frame_block(x, rope)
            x = global_block(frame.reshape(b, s * p, c), rope_global).reshape(b * s, p, c)
            outputs.append(torch.cat([frame, x], dim=-1).view(b, s, p, 2 * c))
        return outputs


class VGGTCameraHead(nn.Module):
    """Camera tokens through ``iterations`` adaLN-modulated trunk passes, each adding a 9-d update.

    The first pass embeds the learned ``empty_pose_tokens``; later passes embed the previous (detached)
    prediction. FoV = relu(accumulated value); translation and quaternion are linear.
    """

    def __init__(self, dim_in: int, iterations: int = 4, depth: int = 4, num_heads: int = 16) -> None:
        super().__init__()
        self.iterations = iterations
        self.trunk = nn.Sequential(*(Block(dim_in, num_heads, layerscale=0.01) for _ in range(depth)))
        self.token_norm = nn.LayerNorm(dim_in)
        self.trunk_norm = nn.LayerNorm(dim_in)
        self.empty_pose_tokens = nn.Parameter(torch.zeros(1, 1, 9))
        self.embed_pose = nn.Linear(9, dim_in)
        self.poseLN_modulation = nn.Sequential(nn.SiLU(), nn.Linear(dim_in, 3 * dim_in))
        self.adaln_norm = nn.LayerNorm(dim_in, elementwise_affine=False, eps=1e-6)
        self.pose_branch = Mlp(dim_in, dim_in // 2, 9)

    def forward(self, tokens: list[Tensor]) -> list[Tensor]:
        """Last-layer tokens ``[B, S, P, dim_in]`` -> one ``[B, S, 9]`` encoding per refinement pass."""
        cam = self.token_norm(tokens[-1][:, :, 0].float())
        b, s, _ = cam.shape
        raw: Tensor | None = None
        out = []
        for _ in range(self.iterations):
            source = self.empty_pose_tokens.expand(b, s, -1) if raw is None else raw.detach()
            shift, scale, gate = self.poseLN_modulation(self.embed_pose(source)).chunk(3, dim=-1)
            x = gate * (self.adaln_norm(cam) * (1 + scale) + shift) + cam
            delta = self.pose_branch(self.trunk_norm(self.trunk(x)))
            raw = delta if raw is None else raw + delta
            out.append(torch.cat([raw[..., :7], F.relu(raw[..., 7:])], dim=-1))
        return out


class VGGT(nn.Module):
    """VGGT with camera, depth and point heads (no track head)."""

    def __init__(self, cfg: VGGTConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or VGGTConfig()
        dim = 2 * cfg.embed_dim
        self.aggregator = VGGTAggregator(cfg)
        self.camera_head = VGGTCameraHead(dim, cfg.camera_iterations)
        dpt: dict[str, Any] = {
            "features": cfg.dpt_features,
            "out_channels": cfg.dpt_out_channels,
            "layers": cfg.dpt_layers,
        }
        self.point_head = DPTHead(dim, cfg.patch_size, 4, "inv_log", **dpt)
        self.depth_head = DPTHead(dim, cfg.patch_size, 2, "exp", **dpt)

    def forward(self, images: Tensor) -> dict[str, Any]:
        """See the module docstring."""
        if images.dim() == 4:
            images = images[None]
        if images.dim() != 5:
            raise ValueError(f"expected frames [S, 3, H, W] or [B, S, 3, H, W], got {tuple(images.shape)}")
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=images.is_cuda):
            tokens = self.aggregator(images)
        start = self.aggregator.patch_start
        with torch.autocast("cuda", enabled=False):
            poses = self.camera_head(tokens)
            depth, depth_conf = self.depth_head(tokens, images, start)
            points, points_conf = self.point_head(tokens, images, start)
        return {
            "pose_enc": poses[-1],
            "pose_enc_list": poses,
            "depth": depth,
            "depth_conf": depth_conf,
            "world_points": points,
            "world_points_conf": points_conf,
        }

    def cameras(self, images: Tensor) -> Tensor:
        """Only the cameras: the last refinement's encodings ``[B, S, 9]``, without the depth and point heads."""
        if images.dim() == 4:
            images = images[None]
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=images.is_cuda):
            tokens = self.aggregator(images)
        with torch.autocast("cuda", enabled=False):
            return self.camera_head(tokens)[-1]

    def load_weights(self, path: str | Path) -> None:
        """Load a local ``facebook/VGGT-1B`` ``model.pt`` (or a ``.safetensors`` of it); track-head keys are ignored."""
        state = {k: v for k, v in read_state_dict(path).items() if not k.startswith("track_head.")}
        strict_load(self, state, source=str(path))
