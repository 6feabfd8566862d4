"""VGGT-Ω aggregator: per-frame tokens ``[camera (1), registers (R), patches (h*w)]`` through alternating
frame attention (within a frame, RoPE on patches) and inter-frame attention (no RoPE): global attention over
every token of every frame, or register attention, where only camera + register tokens of all frames attend
jointly and patch tokens pass through unchanged.

Frame 0 is the reference: its camera and register tokens come from slot 0 of ``camera_token`` /
``register_token``, every other frame's from slot 1. Layer ``i``'s output is
``cat(frame_out_i, inter_out_i)`` of width ``2C``, kept for the cached layers only (None elsewhere).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import Tensor, nn

from annotate.trainer.model.encoder import EncoderConfig, VisionEncoder
from annotate.trainer.model.layers import Block, checkpointed
from annotate.trainer.model.rope import AxialRope, SinCos

IMAGENET_MEAN = (0.485, 0.456, 0.406)
IMAGENET_STD = (0.229, 0.224, 0.225)


def special_tokens(param: Tensor, batch: int, frames: int) -> Tensor:
    """``[1, 2, T, C]`` -> ``[B*S, T, C]``: slot 0 for frame 0, slot 1 for frames 1..S-1."""
    first = param[:, :1].expand(batch, 1, *param.shape[2:])
    rest = param[:, 1:].expand(batch, frames - 1, *param.shape[2:])
    return torch.cat([first, rest], dim=1).reshape(batch * frames, *param.shape[2:])


class Aggregator(nn.Module):
    """Keys ``camera_token``, ``register_token``, ``patch_embed.*``, ``rope_embed.periods``,
    ``frame_blocks.N``, ``inter_frame_blocks.N`` of the released checkpoint."""

    def __init__(
        self,
        *,
        embed_dim: int,
        depth: int,
        num_heads: int,
        mlp_ratio: float,
        num_register_tokens: int,
        register_layers: Sequence[int],
        cached_layers: Sequence[int],
        encoder: EncoderConfig,
        checkpointing: bool = False,
    ) -> None:
        super().__init__()
        if encoder.embed_dim != embed_dim:
            raise ValueError(f"encoder width {encoder.embed_dim} differs from the aggregator's {embed_dim}")
        bad = [i for i in (*register_layers, *cached_layers) if not 0 <= i < depth]
        if bad:
            raise ValueError(f"layer indices {bad} are outside 0..{depth - 1}")
        self.patch_size = encoder.patch_size
        self.depth = depth
        self.checkpointing = checkpointing
        self.register_layers = frozenset(register_layers)
        self.cached_layers = frozenset(cached_layers)
        self.patch_start = 1 + num_register_tokens
        self.camera_token = nn.Parameter(torch.randn(1, 2, 1, embed_dim) * 1e-3)
        self.register_token = nn.Parameter(torch.randn(1, 2, num_register_tokens, embed_dim) * 1e-3)
        self.patch_embed = VisionEncoder(encoder, checkpointing=checkpointing)
        self.rope_embed = AxialRope(embed_dim // num_heads)

        def block() -> Block:
            return Block(embed_dim, num_heads, mlp_ratio=mlp_ratio, qk_norm=True, mask_k_bias=True, layerscale=1e-5)

        self.frame_blocks = nn.ModuleList(block() for _ in range(depth))
        self.inter_frame_blocks = nn.ModuleList(block() for _ in range(depth))
        self.register_buffer("_resnet_mean", torch.tensor(IMAGENET_MEAN).view(1, 1, 3, 1, 1), persistent=False)
        self.register_buffer("_resnet_std", torch.tensor(IMAGENET_STD).view(1, 1, 3, 1, 1), persistent=False)

    def attention_kind(self, layer: int) -> str:
        """``"register"`` or ``"global"`` for inter-frame layer ``layer``."""
        return "register" if layer in self.register_layers else "global"

    def embed(self, images: Tensor, patch_masks: Tensor | None = None) -> Tensor:
        """``[B, S, 3, H, W]`` in [0, 1] -> tokens ``[B*S, 1 + R + h*w, C]``."""
        b, s, _, h, w = images.shape
        x = ((images - self._resnet_mean) / self._resnet_std).reshape(b * s, 3, h, w)
        patches = self.patch_embed(x, patch_masks)
        cam = special_tokens(self.camera_token, b, s).to(patches.dtype)
        reg = special_tokens(self.register_token, b, s).to(patches.dtype)
        return torch.cat([cam, reg, patches], dim=1)

    def _layer(self, i: int, x: Tensor, b: int, s: int, rope: SinCos) -> tuple[Tensor, Tensor]:
        """One frame block then one inter-frame block; ``x`` ``[B*S, P, C]``. Returns (frame out, inter out)."""
        p, c = x.shape[1:]
        frame = self.frame_blocks[i](x, rope)
        block = self.inter_frame_blocks[i]
        if i in self.register_layers:
            k = self.patch_start
            special = block(frame[:, :k].reshape(b, s * k, c)).reshape(b * s, k, c)
            inter = torch.cat([special, frame[:, k:]], dim=1)
        else:
            inter = block(frame.reshape(b, s * p, c)).reshape(b * s, p, c)
        return frame, inter

    def forward(self, images: Tensor, patch_masks: Tensor | None = None) -> list[Tensor | None]:
        """``images`` ``[B, S, 3, H, W]``, values in [0, 1], H and W multiples of the patch size.

        Returns per layer ``[B, S, P, 2C]`` (P = 1 + R + h*w) for cached layers, None for the others.
        """
        b, s, ch, h, w = images.shape
        if ch != 3:
            raise ValueError(f"expected RGB frames [B, S, 3, H, W], got {tuple(images.shape)}")
        if h % self.patch_size or w % self.patch_size:
            raise ValueError(f"frame size {h}x{w} is not a multiple of the patch size {self.patch_size}")
        x = self.embed(images, patch_masks)
        with torch.no_grad():
            rope = self.rope_embed(h // self.patch_size, w // self.patch_size)
        outputs: list[Tensor | None] = []
        for i in range(self.depth):
            if self.checkpointing and torch.is_grad_enabled():
                frame, x = checkpointed(self._layer, i, x, b, s, rope)
            else:
                frame, x = self._layer(i, x, b, s, rope)
            keep = i in self.cached_layers
            outputs.append(torch.cat([frame, x], dim=-1).view(b, s, x.shape[1], -1) if keep else None)
        return outputs
