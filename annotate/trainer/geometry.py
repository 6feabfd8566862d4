"""Batched camera geometry for training: ground-truth normalisation, unprojection and projection.

Shapes: ``B`` samples of ``S`` frames of ``H x W`` pixels. Extrinsics ``[B, S, 3, 4]`` are
camera-from-world ``[R | t]`` in OpenCV axes; intrinsics ``[B, S, 3, 3]`` are pixels with pixel centres at
+0.5 (pixel (col, row) covers [col, col + 1) x [row, row + 1)); depth ``[B, S, H, W]`` is z-depth, 0 = invalid.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


def pixel_centres(h: int, w: int, dtype: torch.dtype, device: torch.device) -> Tensor:
    """``[H, W, 3]`` homogeneous pixel centres ``(col + 0.5, row + 0.5, 1)``."""
    v, u = torch.meshgrid(
        torch.arange(h, dtype=dtype, device=device) + 0.5,
        torch.arange(w, dtype=dtype, device=device) + 0.5,
        indexing="ij",
    )
    return torch.stack([u, v, torch.ones_like(u)], dim=-1)


def unproject(depth: Tensor, extrinsics: Tensor, intrinsics: Tensor) -> Tensor:
    """World points ``[B, S, H, W, 3]`` of every pixel: ``R^T (depth · K^-1 [u, v, 1] - t)``."""
    rays = _rays(depth, intrinsics)
    cam = rays * depth[..., None]
    rot, t = extrinsics[..., :3, :3], extrinsics[..., :3, 3]
    return torch.einsum("bsji,bshwj->bshwi", rot, cam - t[:, :, None, None, :])


def _rays(depth: Tensor, intrinsics: Tensor) -> Tensor:
    """``K^-1 [u, v, 1]`` per pixel: ``[B, S, H, W, 3]`` with z = 1."""
    h, w = depth.shape[-2:]
    pix = pixel_centres(h, w, depth.dtype, depth.device)
    k_inv = torch.linalg.inv(intrinsics.to(depth.dtype))
    return torch.einsum("bsij,hwj->bshwi", k_inv, pix)


def project(points: Tensor, extrinsics: Tensor, intrinsics: Tensor) -> tuple[Tensor, Tensor]:
    """World points ``[..., N, 3]`` into cameras ``[..., 3, 4]``, ``[..., 3, 3]``: pixels ``[..., N, 2]`` and z ``[..., N]``."""
    cam = points @ extrinsics[..., :3, :3].transpose(-1, -2) + extrinsics[..., None, :3, 3]
    z = cam[..., 2]
    uv = cam @ intrinsics.transpose(-1, -2)
    return uv[..., :2] / z.clamp(min=1e-8)[..., None], z


def relative_to_first(extrinsics: Tensor) -> Tensor:
    """``E_i · E_0^-1``: the same cameras in frame 0's camera coordinates (frame 0 becomes ``[I | 0]``)."""
    rot0, t0 = extrinsics[:, :1, :3, :3], extrinsics[:, :1, :3, 3:]
    rot = extrinsics[..., :3, :3] @ rot0.transpose(-1, -2)
    t = extrinsics[..., :3, 3:] - rot @ t0
    return torch.cat([rot, t], dim=-1)


@dataclass(frozen=True)
class NormalisedTargets:
    """Ground truth in frame 0's camera coordinates, scaled so that valid points lie at unit mean distance."""

    extrinsics: Tensor
    """``[B, S, 3, 4]`` camera-from-world, world = frame 0's camera."""
    depth: Tensor
    """``[B, S, H, W]`` scaled z-depth, 0 where invalid."""
    points: Tensor
    """``[B, S, H, W, 3]`` scaled points in frame 0's camera coordinates."""
    valid: Tensor
    """``[B, S, H, W]`` bool."""
    scale: Tensor
    """``[B]`` the mean distance the raw values were divided by."""


def normalise_targets(depth: Tensor, valid: Tensor, extrinsics: Tensor, intrinsics: Tensor) -> NormalisedTargets:
    """Move the ground truth into frame 0's camera frame and divide lengths by the mean valid point distance."""
    valid = valid & (depth > 0) & torch.isfinite(depth)
    depth = torch.where(valid, depth, torch.zeros_like(depth))
    rel = relative_to_first(extrinsics)
    points = unproject(depth, rel, intrinsics)
    dist = points.norm(dim=-1)
    count = valid.flatten(1).sum(-1).clamp(min=1)
    scale = (dist * valid).flatten(1).sum(-1) / count
    scale = torch.where(scale > 0, scale, torch.ones_like(scale))
    s = scale[:, None, None, None]
    rel = torch.cat([rel[..., :3], rel[..., 3:] / scale[:, None, None, None]], dim=-1)
    return NormalisedTargets(extrinsics=rel, depth=depth / s, points=points / s[..., None], valid=valid, scale=scale)
