"""DPT fusion pieces shared by the VGGT-Ω dense head and the original VGGT DPT heads.

Feature maps are ``[B, C, h, w]``. Four aggregator layers are normalised, projected by 1x1 convs and
resized to 4x, 2x, 1x and 1/2x of the patch grid, then fused coarse to fine by ``refinenet4 .. refinenet1``.
The positional embedding is a sin/cos code of a uv grid normalised by the image diagonal, scaled by 0.1.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn


def uv_grid(width: int, height: int, aspect: float, dtype: torch.dtype, device: torch.device) -> Tensor:
    """``[height, width, 2]`` (u, v) cell centres spanning ±aspect/diag and ±1/diag, diag = sqrt(aspect² + 1)."""
    diag = (aspect**2 + 1.0) ** 0.5
    span_x, span_y = aspect / diag, 1.0 / diag
    xs = torch.linspace(-span_x * (width - 1) / width, span_x * (width - 1) / width, width, dtype=dtype, device=device)
    ys = torch.linspace(
        -span_y * (height - 1) / height, span_y * (height - 1) / height, height, dtype=dtype, device=device
    )
    uu, vv = torch.meshgrid(xs, ys, indexing="xy")
    return torch.stack((uu, vv), dim=-1)


def sincos_embed(grid: Tensor, channels: int, omega0: float = 100.0) -> Tensor:
    """``[H, W, 2]`` coordinates to ``[H, W, channels]``: u code in the first half, v in the second."""
    h, w, _ = grid.shape
    quarter = channels // 4
    omega = 1.0 / omega0 ** (torch.arange(quarter, dtype=torch.float64, device=grid.device) / quarter)
    flat = grid.reshape(-1, 2).to(torch.float64)
    parts = []
    for axis in range(2):
        angles = flat[:, axis, None] * omega[None]
        parts += [torch.sin(angles), torch.cos(angles)]
    return torch.cat(parts, dim=-1).float().view(h, w, channels)


def add_pos_embed(x: Tensor, image_w: int, image_h: int, ratio: float = 0.1) -> Tensor:
    """``x + ratio * embed`` for a ``[B, C, h, w]`` map of an ``image_w x image_h`` image."""
    grid = uv_grid(x.shape[-1], x.shape[-2], image_w / image_h, x.dtype, x.device)
    embed = sincos_embed(grid, x.shape[1]).to(x.dtype) * ratio
    return x + embed.permute(2, 0, 1)[None]


class ResidualConvUnit(nn.Module):
    """``conv2(act(conv1(act(x)))) + skip``.

    With ``inplace_relu`` (the original VGGT) the first activation overwrites ``x``, so the skip adds
    ``relu(x)``; without it (VGGT-Ω) the skip adds ``x``.
    """

    def __init__(self, features: int, inplace_relu: bool) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(features, features, kernel_size=3, padding=1)
        self.conv2 = nn.Conv2d(features, features, kernel_size=3, padding=1)
        self.inplace_relu = inplace_relu

    def forward(self, x: Tensor) -> Tensor:
        first = F.relu(x)
        skip = first if self.inplace_relu else x
        return self.conv2(F.relu(self.conv1(first))) + skip


class FusionBlock(nn.Module):
    """``out_conv(resize(rcu2(x + rcu1(skip))))``; ``refinenet4`` has no ``resConfUnit1``.

    ``size`` None doubles the resolution (the original VGGT's finest block); otherwise bilinear
    (align_corners) to ``size``.
    """

    def __init__(self, features: int, has_residual: bool, inplace_relu: bool) -> None:
        super().__init__()
        self.out_conv = nn.Conv2d(features, features, kernel_size=1)
        self.has_residual = has_residual
        if has_residual:
            self.resConfUnit1 = ResidualConvUnit(features, inplace_relu)
        self.resConfUnit2 = ResidualConvUnit(features, inplace_relu)

    def forward(self, x: Tensor, skip: Tensor | None = None, size: Sequence[int] | None = None) -> Tensor:
        if self.has_residual:
            if skip is None:
                raise ValueError("a fusion block with a residual branch needs the skip feature map")
            x = x + self.resConfUnit1(skip)
        x = self.resConfUnit2(x)
        if size is None:
            x = F.interpolate(x, scale_factor=2, mode="bilinear", align_corners=True)
        elif tuple(x.shape[-2:]) != tuple(size):
            x = F.interpolate(x, size=tuple(size), mode="bilinear", align_corners=True)
        return self.out_conv(x)


def resize_layers(out_channels: Sequence[int]) -> nn.ModuleList:
    """x4 and x2 transposed convs, identity, and a stride-2 3x3 conv, one per tapped layer."""
    c = list(out_channels)
    return nn.ModuleList(
        [
            nn.ConvTranspose2d(c[0], c[0], kernel_size=4, stride=4),
            nn.ConvTranspose2d(c[1], c[1], kernel_size=2, stride=2),
            nn.Identity(),
            nn.Conv2d(c[3], c[3], kernel_size=3, stride=2, padding=1),
        ]
    )


def make_scratch(out_channels: Sequence[int], features: int, inplace_relu: bool) -> nn.Module:
    """``layer{1..4}_rn`` (3x3, no bias, to ``features``) and ``refinenet{1..4}``."""
    scratch = nn.Module()
    for i, c in enumerate(out_channels, start=1):
        setattr(scratch, f"layer{i}_rn", nn.Conv2d(c, features, kernel_size=3, padding=1, bias=False))
    for i in range(1, 5):
        setattr(scratch, f"refinenet{i}", FusionBlock(features, has_residual=i != 4, inplace_relu=inplace_relu))
    return scratch


class DPTTrunk(nn.Module):
    """Norm, projections, resizes and fusion from four aggregator layers to one ``[B*S, features, 4h, 4w]`` map.

    ``finest_doubles`` makes ``refinenet1`` upsample 2x (original VGGT, output at 8x the patch grid).
    """

    def __init__(
        self,
        dim_in: int,
        features: int,
        out_channels: Sequence[int],
        layers: Sequence[int],
        *,
        norm_eps: float,
        inplace_relu: bool,
        finest_doubles: bool,
    ) -> None:
        super().__init__()
        self.intermediate_layer_idx = list(layers)
        self.finest_doubles = finest_doubles
        self.norm = nn.LayerNorm(dim_in, eps=norm_eps)
        self.projects = nn.ModuleList(nn.Conv2d(dim_in, c, kernel_size=1) for c in out_channels)
        self.resize_layers = resize_layers(out_channels)
        self.scratch = make_scratch(out_channels, features, inplace_relu)

    def fuse(
        self, tokens: Sequence[Tensor | None], patch_start: int, grid: tuple[int, int], image_hw: tuple[int, int]
    ) -> Tensor:
        """``tokens``: per layer ``[B, S, P, dim_in]``; returns the fused map of all ``B*S`` frames."""
        h, w = grid
        maps = []
        for i, layer in enumerate(self.intermediate_layer_idx):
            x = tokens[layer]
            if x is None:
                raise ValueError(f"aggregator layer {layer} was not kept; add it to the cached layers")
            x = x[:, :, patch_start:].float()
            x = self.norm(x.reshape(-1, x.shape[-2], x.shape[-1]))
            x = x.permute(0, 2, 1).reshape(x.shape[0], -1, h, w)
            x = add_pos_embed(self.projects[i](x), image_hw[1], image_hw[0])
            maps.append(self.resize_layers[i](x))
        s = self.scratch
        l1, l2, l3, l4 = (getattr(s, f"layer{i + 1}_rn")(m) for i, m in enumerate(maps))
        out = s.refinenet4(l4, size=l3.shape[2:])
        out = s.refinenet3(out, l3, size=l2.shape[2:])
        out = s.refinenet2(out, l2, size=l1.shape[2:])
        return s.refinenet1(out, l1, size=None if self.finest_doubles else l1.shape[2:])
