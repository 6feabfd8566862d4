"""A predicted point cloud against a GT scene's surface.

The GT surface is what the GT depth maps see. A point's distance to it is measured along viewing rays:
for each GT frame the ray from the camera centre through the point meets the surface at the GT depth of
the pixel it projects to (inverse depth interpolated bilinearly, exact for a plane; on a depth edge, the
nearest of the four depths around it), and the distance to that hit bounds the point's distance to the
surface from above; the smallest bound over the GT frames is the point's distance. Scene scale is the
median valid GT z-depth.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from annotate.evaluation.matching import match_frames
from stages.common.geometry import camera_centers, project
from stages.common.layout import Scene

#: The four depths around a projected point differ by at most this much (relative) where they are
#: interpolated; past it the point falls on a depth edge of that frame.
EDGE_REL = 0.05


@dataclass(frozen=True)
class CloudAccuracy:
    """``distances``: (M,) point-to-surface bounds in GT units (inf where no GT frame sees the point);
    ``scale``: median GT z-depth; ``within``: share of points closer than ``tolerance`` x ``scale``."""

    distances: np.ndarray
    scale: float
    tolerance: float
    within: float


def gt_scale(gt: Scene) -> float:
    """Median z-depth over the GT's valid pixels (depth > 0 and, where present, its mask)."""
    if gt.depths is None:
        raise ValueError("the GT scene has no depth")
    ok = np.isfinite(gt.depths) & (gt.depths > 0)
    if gt.masks is not None:
        ok &= gt.masks
    return float(np.median(gt.depths[ok]))


def _ray_distances(points: np.ndarray, k: np.ndarray, cam_from_world: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """(M,) distance from each point to where its ray from this camera meets the depth map; inf where it
    projects outside the image or behind the camera, or any of the pixels around it has no depth."""
    h, w = depth.shape
    uv, z = project(k, cam_from_world, points)
    out = np.full(len(points), np.inf)
    ok = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    u, v = uv[ok, 0], uv[ok, 1]
    u0, v0 = np.minimum(np.floor(u).astype(int), w - 2), np.minimum(np.floor(v).astype(int), h - 2)
    fu, fv = u - u0, v - v0
    quad = np.stack([depth[v0, u0], depth[v0, u0 + 1], depth[v0 + 1, u0], depth[v0 + 1, u0 + 1]], axis=1)
    weights = np.stack([(1 - fu) * (1 - fv), fu * (1 - fv), (1 - fu) * fv, fu * fv], axis=1)
    has = np.isfinite(quad) & (quad > 0)
    good = has.all(axis=1)
    q = np.where(has, quad, 1.0)
    smooth = q.max(axis=1) <= q.min(axis=1) * (1 + EDGE_REL)
    hit = 1.0 / np.maximum((weights / q).sum(axis=1), 1e-12)
    rel = np.abs(1.0 - hit / z[ok])
    # on a depth edge the ray meets one of the surfaces the pixels around it see: the nearest of them
    rel = np.where(smooth, rel, np.abs(1.0 - q / z[ok][:, None]).min(axis=1))
    centre = camera_centers(cam_from_world[None])[0]
    d = rel * np.linalg.norm(points[ok] - centre, axis=1)
    idx = np.flatnonzero(ok)
    out[idx[good]] = d[good]
    return out


def surface_distances(points: np.ndarray, gt: Scene) -> np.ndarray:
    """(M,) distance bound of each (M, 3) point (GT world frame) to the GT surface; see the module doc."""
    if gt.depths is None:
        raise ValueError("the GT scene has no depth")
    best = np.full(len(points), np.inf)
    for k, pose, depth in zip(gt.intrinsics, gt.cam_from_worlds, gt.depths, strict=True):
        best = np.minimum(best, _ray_distances(points, k, pose, np.asarray(depth, dtype=np.float64)))
    return best


def align_to_gt(pred: Scene, gt: Scene) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity (s, R, t) taking the prediction's world to the GT's (x_gt = s R x_pred + t), fitted on
    the frames both have (matched by source): R is the chordal mean of the per-frame rotations
    ``R_gt_i^T R_pred_i`` (camera centres alone leave a straight path's roll free), then s and t are the
    least-squares fit of the camera centres."""
    to_pred = match_frames(pred, gt)
    g = np.flatnonzero(to_pred >= 0)
    if len(g) < 2:
        raise ValueError(f"{len(g)} frames shared with the GT; at least 2 are needed to align")
    rp, rg = pred.cam_from_worlds[to_pred[g], :, :3], gt.cam_from_worlds[g, :, :3]
    u, _, vt = np.linalg.svd(np.einsum("nji,njk->ik", rg, rp))
    r = u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt
    cp = camera_centers(pred.cam_from_worlds[to_pred[g]]) @ r.T
    cg = camera_centers(gt.cam_from_worlds[g])
    dp, dg = cp - cp.mean(0), cg - cg.mean(0)
    s = float((dp * dg).sum() / max((dp * dp).sum(), 1e-300))
    return s, r, cg.mean(0) - s * cp.mean(0)


def cloud_accuracy(points: np.ndarray, pred: Scene, gt: Scene, tolerance: float = 0.01) -> CloudAccuracy:
    """(M, 3) points in ``pred``'s world, aligned to the GT by :func:`align_to_gt`, against the GT
    surface; ``tolerance`` is a share of the GT scale."""
    s, r, t = align_to_gt(pred, gt)
    dist = surface_distances(s * np.asarray(points, dtype=np.float64) @ r.T + t, gt)
    scale = gt_scale(gt)
    within = float((dist <= tolerance * scale).mean()) if len(dist) else 0.0
    return CloudAccuracy(dist, scale, tolerance, within)
