"""VGGT-Ω dense head: low-resolution DPT fusion, a per-pixel map to ``u²`` depth and ``u²`` confidence
channels at 1/u of the input, and a pixel shuffle to full resolution (u = patch / 4).

Output: depth ``[B, S, H, W, 1]`` = exp(x) and confidence ``[B, S, H, W]`` = 1 + exp(x), float32.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from annotate.trainer.model.dpt import DPTTrunk, add_pos_embed


def _per_pixel_map(features: int, out: int, hidden: int) -> nn.Module:
    """A 1x1 conv (the released head), or a two-layer per-pixel MLP of width ``hidden`` (the paper's wording)."""
    if hidden <= 0:
        return nn.Conv2d(features, out, kernel_size=1)
    return nn.Sequential(nn.Conv2d(features, hidden, kernel_size=1), nn.GELU(), nn.Conv2d(hidden, out, kernel_size=1))


class DenseHead(DPTTrunk):
    """Depth and confidence from four aggregator layers (keys ``dense_head.*`` of the released checkpoint)."""

    def __init__(
        self,
        dim_in: int,
        patch_size: int,
        features: int,
        out_channels: Sequence[int],
        layers: Sequence[int],
        mlp_hidden: int = 0,
    ) -> None:
        if patch_size % 4:
            raise ValueError(f"the dense head decodes at 1/4 of the patch grid's pixels; patch {patch_size} is not")
        super().__init__(
            dim_in, features, out_channels, layers, norm_eps=1e-5, inplace_relu=False, finest_doubles=False
        )
        self.patch_size = patch_size
        self.shuffle = patch_size // 4
        self.proj = _per_pixel_map(features, self.shuffle**2, mlp_hidden)
        self.proj_conf = _per_pixel_map(features, self.shuffle**2, mlp_hidden)
        last = self.proj_conf[-1] if isinstance(self.proj_conf, nn.Sequential) else self.proj_conf
        nn.init.zeros_(last.weight)
        nn.init.constant_(last.bias, math.log(0.05))  # confidence starts at 1.05

    def forward(self, tokens: Sequence[Tensor | None], images: Tensor, patch_start: int) -> tuple[Tensor, Tensor]:
        """``tokens`` per layer ``[B, S, P, dim_in]``; ``images`` ``[B, S, 3, H, W]``."""
        b, s, _, h, w = images.shape
        grid = (h // self.patch_size, w // self.patch_size)
        fused = add_pos_embed(self.fuse(tokens, patch_start, grid, (h, w)), w, h)
        depth = F.pixel_shuffle(self.proj(fused), self.shuffle).permute(0, 2, 3, 1)
        conf = F.pixel_shuffle(self.proj_conf(fused), self.shuffle)[:, 0]
        depth = torch.exp(depth).view(b, s, h, w, 1)
        conf = (1.0 + torch.exp(conf)).view(b, s, h, w)
        return depth, conf
