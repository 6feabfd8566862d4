"""Rotary position tables for patch tokens on an ``h x w`` grid (row-major token order).

``AxialRope`` is the DINOv3 form used by VGGT-Ω: patch centres ``(i + 0.5) / max(h, w)`` mapped to
[-1, 1], angles ``2π · coord / period`` laid out as ``[D/4 row angles, D/4 column angles]`` and tiled
twice, applied rotate-half style over the whole head (dim ``i`` pairs with ``i + D/2``). The
``periods`` buffer is persistent because the released checkpoints store it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import Tensor, nn


def rotate_half(x: Tensor) -> Tensor:
    """``[x1, x2] -> [-x2, x1]`` over the last dimension."""
    x1, x2 = x.chunk(2, dim=-1)
    return torch.cat([-x2, x1], dim=-1)


@dataclass(frozen=True)
class SinCos:
    """sin/cos tables ``[P, D]`` for the last ``P`` tokens of a sequence; earlier tokens stay unrotated.

    Rotation runs in the tables' dtype (float32 for VGGT-Ω, as upstream pins it) and returns q/k's dtype.
    """

    sin: Tensor
    cos: Tensor

    def __len__(self) -> int:
        return self.sin.shape[-2]

    def apply(self, x: Tensor) -> Tensor:
        prefix = x.shape[-2] - len(self)
        if prefix < 0:
            raise ValueError(f"rotary table covers {len(self)} tokens, the sequence has {x.shape[-2]}")
        head, tail = x[..., :prefix, :], x[..., prefix:, :].to(self.sin.dtype)
        tail = tail * self.cos + rotate_half(tail) * self.sin
        return torch.cat([head, tail.to(x.dtype)], dim=-2)


class AxialRope(nn.Module):
    """DINOv3 rotary embedding (``normalize_coords="max"``) for heads of width ``head_dim``."""

    def __init__(self, head_dim: int, base: float = 100.0, dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        if head_dim % 4:
            raise ValueError(f"axial RoPE needs a head width divisible by 4, got {head_dim}")
        self.base = base
        self.dtype = dtype
        self.register_buffer("periods", torch.empty(head_dim // 4, dtype=dtype))
        self.reset_periods()

    def reset_periods(self) -> None:
        quarter = self.periods.numel()
        exponent = 2 * torch.arange(quarter, dtype=self.dtype, device=self.periods.device) / (2 * quarter)
        with torch.no_grad():
            self.periods.copy_(self.base**exponent)

    def forward(self, h: int, w: int) -> SinCos:
        """Tables for an ``h x w`` patch grid: ``[h*w, head_dim]`` each, float32."""
        kw = {"device": self.periods.device, "dtype": self.dtype}
        longest = max(h, w)
        rows = torch.arange(0.5, h, **kw) / longest
        cols = torch.arange(0.5, w, **kw) / longest
        coords = torch.stack(torch.meshgrid(rows, cols, indexing="ij"), dim=-1).flatten(0, 1)
        coords = 2.0 * coords - 1.0  # [h*w, 2] in [-1, 1]
        angles = 2 * math.pi * coords[:, :, None] / self.periods[None, None, :]
        angles = angles.flatten(1, 2).tile(2)
        return SinCos(sin=torch.sin(angles), cos=torch.cos(angles))
