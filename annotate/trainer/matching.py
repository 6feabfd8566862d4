"""Positive and negative patch pairs for the matching loss, from ground-truth geometry.

Positives: valid pixels of a query frame are unprojected, projected into a target frame, and kept when
they land inside the image (away from a border) and agree with the target's depth; a query patch pairs
with every target patch that receives more than ``overlap`` of its pixels. Negatives: random patch pairs
whose target centre lies far from the query centre's epipolar line and whose mean colours differ.
Patches are indexed row-major on the ``h x w`` patch grid. Randomness comes from torch's global RNG.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from annotate.trainer.geometry import NormalisedTargets, project


@dataclass(frozen=True)
class MatchConfig:
    """Pair sampling of the matching loss."""

    frame_pairs: int = 4
    """Ordered frame pairs sampled per sample."""
    queries: int = 32
    """Query patches sampled per frame pair, with probability proportional to their correspondences."""
    overlap: float = 0.1
    """Share of a query patch's pixels a target patch must receive to be a positive (the paper's 10 %)."""
    depth_tolerance: float = 0.01
    """Relative depth agreement a projection needs with the target depth (the paper's 1 %)."""
    border_px: int = 4
    """Projections this close to the image edge are dropped (the paper's 4 pixels)."""
    stride: int = 2
    """Query pixels are taken on this pixel grid to bound the cost."""
    min_projections: int = 4
    """A query patch needs this many valid projections to be sampled."""
    epipolar_patches: float = 2.0
    """A negative's target centre lies at least this many patch sides from the epipolar line (Sampson)."""
    color_distance: float = 0.1
    """A negative's mean RGB colours (in [0, 1]) differ by at least this L2 distance."""


def _skew(t: Tensor) -> Tensor:
    z = torch.zeros_like(t[0])
    return torch.stack([torch.stack([z, -t[2], t[1]]), torch.stack([t[2], z, -t[0]]), torch.stack([-t[1], t[0], z])])


def fundamental(ext_i: Tensor, k_i: Tensor, ext_j: Tensor, k_j: Tensor) -> Tensor:
    """``F`` with ``x_j^T F x_i = 0`` for homogeneous pixels of camera i and camera j (each ``[3, 4]``, ``[3, 3]``)."""
    rot = ext_j[:, :3] @ ext_i[:, :3].T
    t = ext_j[:, 3] - rot @ ext_i[:, 3]
    essential = _skew(t) @ rot
    return torch.linalg.inv(k_j).T @ essential @ torch.linalg.inv(k_i)


def sampson(f: Tensor, x_i: Tensor, x_j: Tensor) -> Tensor:
    """First-order geometric distance (pixels) of homogeneous pixel pairs ``[N, 3]`` to ``F``."""
    fx = x_i @ f.T
    ftx = x_j @ f
    num = (x_j * fx).sum(-1)
    den = fx[:, 0] ** 2 + fx[:, 1] ** 2 + ftx[:, 0] ** 2 + ftx[:, 1] ** 2
    return num.abs() / den.clamp(min=1e-12).sqrt()


def _positives(targets, intrinsics, b, i, j, patch, cfg) -> tuple[Tensor, Tensor] | None:
    depth, valid = targets.depth[b], targets.valid[b]
    h, w = depth.shape[-2:]
    gh, gw = h // patch, w // patch
    ys, xs = torch.nonzero(valid[i, :: cfg.stride, :: cfg.stride], as_tuple=True)
    ys, xs = ys * cfg.stride, xs * cfg.stride
    if ys.numel() == 0:
        return None
    points = targets.points[b, i, ys, xs]
    uv, z = project(points, targets.extrinsics[b, j], intrinsics[b, j])
    u, v = uv[:, 0], uv[:, 1]
    inside = (u >= cfg.border_px) & (u < w - cfg.border_px) & (v >= cfg.border_px) & (v < h - cfg.border_px) & (z > 0)
    col, row = u.floor().long().clamp(0, w - 1), v.floor().long().clamp(0, h - 1)
    target_depth = depth[j, row, col]
    agree = inside & valid[j, row, col] & ((z - target_depth).abs() <= cfg.depth_tolerance * target_depth)
    n = gh * gw
    query = (ys // patch) * gw + xs // patch
    target = (row // patch) * gw + col // patch
    per_query = torch.bincount(query, minlength=n).clamp(min=1)
    counts = torch.bincount(query[agree] * n + target[agree], minlength=n * n).view(n, n)
    landed = counts.sum(1)
    eligible = landed >= cfg.min_projections
    if not bool(eligible.any()):
        return None
    k = min(cfg.queries, int(eligible.sum()))
    chosen = torch.multinomial(landed.float() * eligible, k, replacement=False)
    ratio = counts[chosen] / per_query[chosen, None]
    q_idx, t_idx = torch.nonzero(ratio > cfg.overlap, as_tuple=True)
    return chosen[q_idx], t_idx


def _negatives(targets, intrinsics, images, b, i, j, patch, count, cfg) -> tuple[Tensor, Tensor]:
    h, w = targets.depth.shape[-2:]
    gh, gw = h // patch, w // patch
    n = gh * gw
    q = torch.randint(0, n, (16 * count,))
    t = torch.randint(0, n, (16 * count,))
    centre = lambda p: torch.stack(  # noqa: E731
        [(p % gw + 0.5) * patch, (p // gw + 0.5) * patch, torch.ones(p.shape[0])], dim=-1
    ).to(targets.depth.dtype)
    f = fundamental(targets.extrinsics[b, i], intrinsics[b, i], targets.extrinsics[b, j], intrinsics[b, j])
    far = sampson(f, centre(q), centre(t)) > cfg.epipolar_patches * patch
    pooled = torch.nn.functional.avg_pool2d(images[b, [i, j]].float(), patch)  # [2, 3, gh, gw]
    colours = pooled.flatten(2).transpose(1, 2)  # [2, n, 3]
    different = (colours[0, q] - colours[1, t]).norm(dim=-1) > cfg.color_distance
    keep = torch.nonzero(far & different).squeeze(-1)[:count]
    return q[keep], t[keep]


def sample_pairs(
    targets: NormalisedTargets, intrinsics: Tensor, images: Tensor, patch: int, cfg: MatchConfig
) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor, Tensor] | None:
    """``(b, i, query_patch, j, target_patch, positive)`` index tensors of balanced pairs, or None when none."""
    batch, frames = targets.depth.shape[:2]
    if frames < 2:
        return None
    rows: list[tuple[int, int, Tensor, int, Tensor, bool]] = []
    for b in range(batch):
        for _ in range(cfg.frame_pairs):
            i, j = torch.randperm(frames)[:2].tolist()
            pos = _positives(targets, intrinsics, b, i, j, patch, cfg)
            if pos is None or pos[0].numel() == 0:
                continue
            rows.append((b, i, pos[0], j, pos[1], True))
            neg = _negatives(targets, intrinsics, images, b, i, j, patch, pos[0].numel(), cfg)
            rows.append((b, i, neg[0], j, neg[1], False))
    if not rows:
        return None
    full = lambda value, like: torch.full_like(like, value)  # noqa: E731
    return (
        torch.cat([full(r[0], r[2]) for r in rows]),
        torch.cat([full(r[1], r[2]) for r in rows]),
        torch.cat([r[2] for r in rows]),
        torch.cat([full(r[3], r[2]) for r in rows]),
        torch.cat([r[4] for r in rows]),
        torch.cat([torch.full(r[2].shape, r[5], dtype=torch.bool) for r in rows]),
    )
