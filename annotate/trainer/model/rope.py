"""Rotary position tables for patch tokens on an ``h x w`` grid (row-major token order).

``GridRope2D`` is the original VGGT's form: integer positions (row + 1, col + 1) for patches and (0, 0) for
the camera and register tokens; the first half of each head rotates by the row, the second by the column,
each half rotate-half style with ``D/4`` frequencies ``1 / base^(2i / (D/2))``.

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


@dataclass(frozen=True)
class HalvesSinCos:
    """Row and column tables ``[N, D/2]`` covering every token of a sequence; applied to each half of a head."""

    sin_y: Tensor
    cos_y: Tensor
    sin_x: Tensor
    cos_x: Tensor

    def __len__(self) -> int:
        return self.sin_y.shape[-2]

    def tile(self, repeats: int) -> HalvesSinCos:
        """The same tables for ``repeats`` frames laid one after another (global attention)."""
        return HalvesSinCos(*(t.repeat(repeats, 1) for t in (self.sin_y, self.cos_y, self.sin_x, self.cos_x)))

    def apply(self, x: Tensor) -> Tensor:
        if x.shape[-2] != len(self):
            raise ValueError(f"rotary table covers {len(self)} tokens, the sequence has {x.shape[-2]}")
        y, xx = x.chunk(2, dim=-1)
        sin_y, cos_y, sin_x, cos_x = (t.to(x.dtype) for t in (self.sin_y, self.cos_y, self.sin_x, self.cos_x))
        y = y * cos_y + rotate_half(y) * sin_y
        xx = xx * cos_x + rotate_half(xx) * sin_x
        return torch.cat([y, xx], dim=-1)


class GridRope2D(nn.Module):
    """The original VGGT's 2D RoPE (frequency base 100) for heads of width ``head_dim``; no parameters."""

    def __init__(self, head_dim: int, base: float = 100.0) -> None:
        super().__init__()
        if head_dim % 4:
            raise ValueError(f"2D RoPE needs a head width divisible by 4, got {head_dim}")
        self.head_dim = head_dim
        self.base = base

    def forward(self, h: int, w: int, n_special: int, device: torch.device | None = None) -> HalvesSinCos:
        """Tables for one frame: ``n_special`` unrotated tokens, then an ``h x w`` patch grid (row-major)."""
        half = self.head_dim // 2
        inv_freq = 1.0 / self.base ** (torch.arange(0, half, 2, device=device).float() / half)
        rows = torch.arange(h, device=device).repeat_interleave(w) + 1
        cols = torch.arange(w, device=device).repeat(h) + 1
        zeros = torch.zeros(n_special, dtype=rows.dtype, device=device)
        tables = []
        for pos in (torch.cat([zeros, rows]), torch.cat([zeros, cols])):
            angles = pos.float()[:, None] * inv_freq[None]
            angles = torch.cat([angles, angles], dim=-1)
            tables += [angles.sin(), angles.cos()]
        return HalvesSinCos(sin_y=tables[0], cos_y=tables[1], sin_x=tables[2], cos_x=tables[3])
