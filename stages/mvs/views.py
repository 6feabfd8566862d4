"""Source-view selection and depth ranges, from a sparse model or from the cameras alone.

With a sparse model (COLMAP's way): a candidate source view of frame i scores the points both see,
each weighted by how well its triangulation angle suits stereo (``min(angle / good_angle, 1)^2``,
zero below ``min_angle``); the depth range is a percentile range of the z-depths of the points frame i
sees, widened by a margin. Without points: candidates within ``max_view_angle`` of the reference's viewing
direction score their baseline, damped by that angle, and the depth range follows from the
baselines and the angle limits (``b / (2 tan(theta / 2))``).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stages.common.geometry import camera_centers, project

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class ViewOptions:
    """View-selection parameters."""

    num_sources: int = 4  #: source views per reference frame
    min_angle: float = 1.0  #: triangulation angles below this add nothing, degrees
    good_angle: float = 10.0  #: triangulation angle with full weight, degrees
    max_view_angle: float = 45.0  #: cameras-only: largest angle between viewing directions, degrees
    view_angle_scale: float = 20.0  #: cameras-only: baseline score decays as exp(-(angle / this)^2), degrees
    max_triangulation_angle: float = 60.0  #: cameras-only: sets the nearest depth, degrees
    min_triangulation_angle: float = 0.5  #: cameras-only: sets the farthest depth, degrees
    depth_percentiles: tuple[float, float] = (1.0, 99.0)  #: sparse: z-depth percentiles of visible points
    depth_margin: float = 0.25  #: sparse: range widened to [lo / (1 + m), hi * (1 + m)]


@dataclass
class SparsePoints:
    """A sparse model reduced to what MVS needs. ``xyz``: (P, 3) world points; ``visible``: per frame the
    indices into ``xyz`` of the points it observes."""

    xyz: np.ndarray
    visible: list[np.ndarray]


def read_sparse(model_dir: str | Path, image_names: list[str]) -> SparsePoints | None:
    """Points and per-frame visibility of a COLMAP model, frames matched by image name (None when the
    model has no points)."""
    import pycolmap

    rec = pycolmap.Reconstruction(str(model_dir))
    ids = sorted(rec.points3D.keys())
    if not ids:
        return None
    index = {pid: k for k, pid in enumerate(ids)}
    xyz = np.array([rec.points3D[p].xyz for p in ids], dtype=np.float64)
    by_name = {img.name: img for img in rec.images.values()}
    visible = []
    for name in image_names:
        img = by_name.get(name)
        if img is None:
            visible.append(np.zeros(0, dtype=np.int64))
            continue
        pts = [index[p.point3D_id] for p in img.points2D if p.has_point3D() and p.point3D_id in index]
        visible.append(np.unique(np.asarray(pts, dtype=np.int64)))
    return SparsePoints(xyz=xyz, visible=visible)


def _view_dirs(cams: np.ndarray) -> np.ndarray:
    return cams[:, 2, :3]  # third row of R: the optical axis in world coordinates


def select_sources_sparse(cams: np.ndarray, sparse: SparsePoints, opts: ViewOptions) -> list[list[int]]:
    """Per frame up to ``num_sources`` source frames ranked by angle-weighted shared points."""
    centres = camera_centers(cams)
    n = len(cams)
    out = []
    for i in range(n):
        scores = np.zeros(n)
        vi = sparse.visible[i]
        for j in range(n):
            if j == i or len(vi) == 0:
                continue
            shared = np.intersect1d(vi, sparse.visible[j], assume_unique=True)
            if len(shared) == 0:
                continue
            p = sparse.xyz[shared]
            a, b = p - centres[i], p - centres[j]
            cos = (a * b).sum(-1) / np.maximum(np.linalg.norm(a, axis=-1) * np.linalg.norm(b, axis=-1), 1e-12)
            ang = np.degrees(np.arccos(np.clip(cos, -1, 1)))
            wt = np.where(ang < opts.min_angle, 0.0, np.minimum(ang / opts.good_angle, 1.0) ** 2)
            scores[j] = wt.sum()
        order = [int(j) for j in np.argsort(-scores, kind="stable") if scores[j] > 0]
        out.append(order[: opts.num_sources])
    return out


def depth_ranges_sparse(
    cams: np.ndarray, intrinsics: np.ndarray, sparse: SparsePoints, opts: ViewOptions
) -> np.ndarray | None:
    """(N, 2) z-depth ranges from the points each frame sees; None where a frame sees fewer than 10
    (the caller falls back to the camera geometry)."""
    out = np.full((len(cams), 2), np.nan)
    for i, cam in enumerate(cams):
        vis = sparse.visible[i]
        if len(vis) < 10:
            continue
        _, z = project(intrinsics[i], cam, sparse.xyz[vis])
        z = z[z > 0]
        if len(z) < 10:
            continue
        lo, hi = np.percentile(z, opts.depth_percentiles)
        out[i] = (lo / (1 + opts.depth_margin), hi * (1 + opts.depth_margin))
    return out


def select_sources_cameras(cams: np.ndarray, opts: ViewOptions) -> list[list[int]]:
    """Per frame up to ``num_sources`` frames within ``max_view_angle``, ranked by
    ``baseline * exp(-(angle / view_angle_scale)^2)`` (wide baselines, but not too oblique)."""
    centres = camera_centers(cams)
    dirs = _view_dirs(cams)
    cos_max = np.cos(np.radians(opts.max_view_angle))
    out = []
    for i in range(len(cams)):
        cosang = dirs @ dirs[i]
        base = np.linalg.norm(centres - centres[i], axis=-1)
        ang = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
        score = base * np.exp(-((ang / opts.view_angle_scale) ** 2))
        score = np.where((cosang >= cos_max) & (base > 1e-9), score, 0.0)
        score[i] = 0
        order = [int(j) for j in np.argsort(-score, kind="stable") if score[j] > 0]
        out.append(order[: opts.num_sources])
    return out


def depth_ranges_cameras(cams: np.ndarray, sources: list[list[int]], opts: ViewOptions) -> np.ndarray:
    """(N, 2) z-depth ranges implied by the baselines to the chosen sources and the angle limits."""
    centres = camera_centers(cams)
    out = np.full((len(cams), 2), np.nan)
    t_max = np.tan(np.radians(opts.max_triangulation_angle) / 2)
    t_min = np.tan(np.radians(opts.min_triangulation_angle) / 2)
    for i, src in enumerate(sources):
        if not src:
            continue
        b = np.linalg.norm(centres[src] - centres[i], axis=-1)
        out[i] = (b.min() / (2 * t_max), b.max() / (2 * t_min))
    return out
