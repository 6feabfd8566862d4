"""The original VGGT's full-resolution DPT head (its depth and point heads).

Fusion as in ``dpt.DPTTrunk`` with in-place ReLUs and a finest block that doubles the resolution, then
``scratch.output_conv1`` (3x3, features -> features/2), bilinear resize to the input size, the positional
embedding, and ``scratch.output_conv2`` (3x3 -> 32, ReLU, 1x1 -> ``output_dim``). The last channel is the
confidence ``1 + exp(x)``; the others are ``exp(x)`` (depth, ``[B, S, H, W, 1]``) or ``sign(x)·(exp|x| - 1)``
(points, ``[B, S, H, W, 3]``).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from annotate.trainer.model.dpt import DPTTrunk, add_pos_embed

ACTIVATIONS = {
    "exp": torch.exp,
    "inv_log": lambda x: torch.sign(x) * torch.expm1(x.abs()),
    "linear": lambda x: x,
}


class DPTHead(DPTTrunk):
    """Keys ``norm``, ``projects``, ``resize_layers``, ``scratch.*`` of VGGT's ``depth_head`` / ``point_head``."""

    def __init__(
        self,
        dim_in: int,
        patch_size: int = 14,
        output_dim: int = 2,
        activation: str = "exp",
        features: int = 256,
        out_channels: Sequence[int] = (256, 512, 1024, 1024),
        layers: Sequence[int] = (4, 11, 17, 23),
    ) -> None:
        if activation not in ACTIVATIONS:
            raise ValueError(f"unknown activation {activation!r}; choose one of {', '.join(ACTIVATIONS)}")
        super().__init__(dim_in, features, out_channels, layers, norm_eps=1e-5, inplace_relu=True, finest_doubles=True)
        self.patch_size = patch_size
        self.activation = activation
        self.scratch.output_conv1 = nn.Conv2d(features, features // 2, kernel_size=3, padding=1)
        self.scratch.output_conv2 = nn.Sequential(
            nn.Conv2d(features // 2, 32, kernel_size=3, padding=1),
            nn.ReLU(inplace=True),
            nn.Conv2d(32, output_dim, kernel_size=1),
        )

    def forward(self, tokens: Sequence[Tensor | None], images: Tensor, patch_start: int) -> tuple[Tensor, Tensor]:
        """``tokens`` per layer ``[B, S, P, dim_in]``; ``images`` ``[B, S, 3, H, W]`` -> (values, confidence)."""
        b, s, _, h, w = images.shape
        grid = (h // self.patch_size, w // self.patch_size)
        x = self.scratch.output_conv1(self.fuse(tokens, patch_start, grid, (h, w)))
        size = (grid[0] * self.patch_size, grid[1] * self.patch_size)
        x = add_pos_embed(F.interpolate(x, size=size, mode="bilinear", align_corners=True), w, h)
        x = self.scratch.output_conv2(x).permute(0, 2, 3, 1)
        values = ACTIVATIONS[self.activation](x[..., :-1])
        conf = 1.0 + torch.exp(x[..., -1])
        return values.view(b, s, *values.shape[1:]), conf.view(b, s, *conf.shape[1:])
