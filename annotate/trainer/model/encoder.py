"""Patch-16 ViT image encoder in the DINOv3 layout (cls + storage tokens, axial RoPE, no absolute positions).

Input ``[B, 3, H, W]`` ImageNet-normalised images with ``H`` and ``W`` multiples of the patch size;
output ``[B, h*w, C]`` final-norm patch tokens, row-major over the ``h x w`` patch grid. Key names follow
DINOv3 (``patch_embed.proj``, ``cls_token``, ``storage_tokens``, ``mask_token``, ``rope_embed.periods``,
``blocks.N``, ``norm``), so a local DINOv3 state dict loads into it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import torch
from torch import Tensor, nn

from annotate.trainer.model.layers import Block, checkpointed, init_vit_weights
from annotate.trainer.model.rope import AxialRope


@dataclass(frozen=True)
class EncoderConfig:
    """Sizes of the image encoder."""

    embed_dim: int = 1024
    """Token width C."""
    depth: int = 24
    """Number of transformer blocks."""
    num_heads: int = 16
    """Attention heads per block."""
    ffn_ratio: float = 4.0
    """MLP hidden width as a multiple of C."""
    patch_size: int = 16
    """Square patch side in pixels."""
    n_storage_tokens: int = 4
    """DINOv3 storage (register) tokens after the cls token."""
    layerscale_init: float = 1e-5
    """Initial LayerScale value of a randomly initialised encoder."""
    rope_base: float = 100.0
    """RoPE period base."""


class PatchEmbed(nn.Module):
    """Non-overlapping ``patch x patch`` convolution: ``[B, 3, H, W] -> [B, h, w, C]``."""

    def __init__(self, patch_size: int, embed_dim: int) -> None:
        super().__init__()
        self.proj = nn.Conv2d(3, embed_dim, kernel_size=patch_size, stride=patch_size)

    def forward(self, x: Tensor) -> Tensor:
        return self.proj(x).permute(0, 2, 3, 1)


class VisionEncoder(nn.Module):
    """DINOv3-style ViT returning normalised patch tokens."""

    def __init__(self, cfg: EncoderConfig, checkpointing: bool = False) -> None:
        super().__init__()
        self.cfg = cfg
        self.checkpointing = checkpointing
        c = cfg.embed_dim
        self.patch_embed = PatchEmbed(cfg.patch_size, c)
        self.cls_token = nn.Parameter(torch.zeros(1, 1, c))
        self.storage_tokens = nn.Parameter(torch.zeros(1, cfg.n_storage_tokens, c))
        self.rope_embed = AxialRope(c // cfg.num_heads, base=cfg.rope_base)
        self.blocks = nn.ModuleList(
            Block(c, cfg.num_heads, mlp_ratio=cfg.ffn_ratio, mask_k_bias=True, layerscale=cfg.layerscale_init)
            for _ in range(cfg.depth)
        )
        self.norm = nn.LayerNorm(c, eps=1e-5)
        self.mask_token = nn.Parameter(torch.zeros(1, c))
        self.reset_parameters()

    @property
    def n_prefix(self) -> int:
        """cls + storage tokens ahead of the patches."""
        return 1 + self.cfg.n_storage_tokens

    def reset_parameters(self) -> None:
        init_vit_weights(self)
        nn.init.normal_(self.cls_token, std=0.02)
        nn.init.normal_(self.storage_tokens, std=0.02)
        nn.init.zeros_(self.mask_token)
        self.rope_embed.reset_periods()

    def forward(self, images: Tensor, masks: Tensor | None = None) -> Tensor:
        """``images`` ``[B, 3, H, W]``; ``masks`` ``[B, h*w]`` bool puts the mask token on those patches."""
        x = self.patch_embed(images)
        batch, h, w, _c = x.shape
        x = x.flatten(1, 2)
        cls = self.cls_token
        if masks is not None:
            x = torch.where(masks[..., None], self.mask_token.to(x.dtype)[None], x)
        else:
            cls = cls + 0 * self.mask_token  # every parameter takes part in the graph, as DDP requires
        prefix = torch.cat([cls, self.storage_tokens], dim=1).expand(batch, -1, -1)
        x = torch.cat([prefix.to(x.dtype), x], dim=1)
        rope = self.rope_embed(h, w)
        for block in self.blocks:
            x = checkpointed(block, x, rope) if self.checkpointing and torch.is_grad_enabled() else block(x, rope)
        return self.norm(x)[:, self.n_prefix :]


# DINOv3 training heads and norms that an encoder-only state dict may carry and that inference never uses.
_IGNORED_ENCODER_KEYS = ("local_cls_norm.", "cls_norm.", "head.", "dino_head.", "ibot_head.")


def load_encoder_weights(encoder: VisionEncoder, path: str | Path) -> None:
    """Load a local DINOv3 ViT state dict (``.pth``/``.pt`` or ``.safetensors``) into ``encoder``, strictly.

    Prefixes ``teacher.backbone.``, ``backbone.`` and ``aggregator.patch_embed.`` are stripped; unused training
    norms and heads are dropped. Raises ``CheckpointMismatch`` when keys or shapes do not fit.
    """
    from annotate.trainer.model.checkpoint import read_state_dict, strict_load

    state = read_state_dict(path)
    for prefix in ("teacher.backbone.", "student.backbone.", "backbone.", "aggregator.patch_embed."):
        if any(k.startswith(prefix) for k in state):
            state = {k[len(prefix) :]: v for k, v in state.items() if k.startswith(prefix)}
            break
    state = {k: v for k, v in state.items() if not k.startswith(_IGNORED_ENCODER_KEYS)}
    if "blocks.0.attn.qkv.bias_mask" not in state:
        for i, block in enumerate(encoder.blocks):
            state[f"blocks.{i}.attn.qkv.bias_mask"] = block.attn.qkv.bias_mask.detach().clone()
    strict_load(encoder, state, source=str(path))
