"""Point-cloud features: parallax angle, PCA shape and noise level (paper supplement, "Annotation
Filtering Criteria"), from sparse SfM points or from points back-projected from depth maps.

Points are world coordinates (M, 3) in the frame of the camera-from-world poses they come with.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from classifiers.geometry import camera_centers, project, unproject_depth
from classifiers.trajectory import pca_shape

__all__ = ["depth_points", "noise_fraction", "parallax_median_deg", "point_features", "visibility_by_projection"]


def parallax_median_deg(points: np.ndarray, centers: np.ndarray, visibility: np.ndarray, chunk: int = 256) -> float:
    """Median over points of the largest angle (degrees) any two observing cameras subtend at the point.

    ``points`` (M, 3) and camera ``centers`` (N, 3), world frame; ``visibility`` (M, N) bool. Points seen
    by fewer than two cameras are skipped; NaN when none is left.
    """
    vis = np.asarray(visibility, dtype=bool)
    keep = vis.sum(1) >= 2
    if not keep.any():
        return float("nan")
    p, vis = points[keep], vis[keep]
    best = np.empty(len(p))
    for s in range(0, len(p), chunk):  # (chunk, N, N) Gram matrices bound the memory
        rays = centers[None, :, :] - p[s : s + chunk, None, :]
        rays /= np.maximum(np.linalg.norm(rays, axis=-1, keepdims=True), 1e-12)
        gram = np.einsum("mni,mki->mnk", rays, rays)
        v = vis[s : s + chunk]
        best[s : s + chunk] = np.where(v[:, :, None] & v[:, None, :], gram, 1.0).min(axis=(1, 2))
    return float(np.median(np.degrees(np.arccos(np.clip(best, -1.0, 1.0)))))


def noise_fraction(points: np.ndarray, k: int = 8) -> tuple[float, np.ndarray]:
    """Statistical outlier share: a point is noise when its mean distance to its ``k`` nearest neighbours
    exceeds the mean of that distance over all points by more than two standard deviations.

    Returns (fraction in [0, 1], (M,) bool inlier mask). Needs at least k + 1 points (else NaN, all in).
    """
    m = len(points)
    if m <= k:
        return float("nan"), np.ones(m, dtype=bool)
    dist, _ = cKDTree(points).query(points, k=k + 1)
    d = dist[:, 1:].mean(axis=1)
    noise = d > d.mean() + 2 * d.std()
    return float(noise.mean()), ~noise


def visibility_by_projection(
    points: np.ndarray,
    cam_from_worlds: np.ndarray,
    intrinsics: np.ndarray,
    size: tuple[int, int],
    depths: np.ndarray | None = None,
    depth_tol: float = 0.03,
) -> np.ndarray:
    """(M, N) bool: point m projects inside image n (``size`` = (W, H)) in front of the camera, and, when
    ``depths`` (N, H, W) are given, is not behind the depth map by more than ``depth_tol`` (relative)."""
    w, h = size
    vis = np.zeros((len(points), len(cam_from_worlds)), dtype=bool)
    for j, (pose, k) in enumerate(zip(cam_from_worlds, intrinsics, strict=True)):
        uv, z = project(k, pose, points)
        ui, vi = np.round(uv[:, 0]), np.round(uv[:, 1])
        ok = (z > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        if depths is not None:
            d = np.zeros(len(points))
            d[ok] = depths[j][vi[ok].astype(int), ui[ok].astype(int)]
            ok &= (d > 0) & (z <= d * (1 + depth_tol))
        vis[:, j] = ok
    return vis


def depth_points(
    cam_from_worlds: np.ndarray,
    intrinsics: np.ndarray,
    depths: np.ndarray,
    masks: np.ndarray | None = None,
    max_points: int = 3000,
    seed: int = 0,
) -> np.ndarray:
    """Up to ``max_points`` world points (M, 3) back-projected from valid depth pixels (depth > 0 and,
    when given, mask true) of every frame, sampled evenly per frame with a fixed seed."""
    rng = np.random.default_rng(seed)
    per_frame = max(1, max_points // max(1, len(depths)))
    out = []
    for i, (pose, k, d) in enumerate(zip(cam_from_worlds, intrinsics, depths, strict=True)):
        ok = np.isfinite(d) & (d > 0)
        if masks is not None:
            ok &= masks[i]
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            continue
        pick = rng.choice(idx, size=min(per_frame, len(idx)), replace=False)
        out.append(unproject_depth(k, pose, np.where(ok, d, 0.0)).reshape(-1, 3)[pick])
    return np.concatenate(out) if out else np.zeros((0, 3))


def point_features(
    points: np.ndarray,
    cam_from_worlds: np.ndarray,
    visibility: np.ndarray | None,
    track_lengths: Sequence[float] | None = None,
    reproj_errors: Sequence[float] | None = None,
    max_points: int = 3000,
) -> dict[str, float]:
    """``n_points``, ``parallax_median_deg``, ``pca_linearity/planarity/scattering`` (of the noise-free
    points), ``noise_fraction``, ``baseline_ratio`` (largest camera-centre distance / median camera-to-
    point distance), ``track_length_mean`` and ``reproj_error_mean`` (NaN without track info).

    ``points`` (M, 3) world; ``visibility`` (M, N) bool or None (parallax is then NaN). Points beyond
    ``max_points`` are subsampled deterministically (every k-th).
    """
    nan = float("nan")
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    finite = np.all(np.isfinite(pts), axis=1)
    pts = pts[finite]
    vis = None if visibility is None else np.asarray(visibility, dtype=bool)[finite]
    f: dict[str, float] = {"n_points": float(len(pts))}
    if len(pts) > max_points:
        step = int(np.ceil(len(pts) / max_points))
        pts = pts[::step]
        vis = None if vis is None else vis[::step]
    centers = camera_centers(cam_from_worlds)
    f["parallax_median_deg"] = parallax_median_deg(pts, centers, vis) if vis is not None and len(pts) else nan
    frac, inlier = noise_fraction(pts)
    f["noise_fraction"] = frac
    if inlier.sum() >= 4:
        f["pca_linearity"], f["pca_planarity"], f["pca_scattering"] = pca_shape(pts[inlier])
    else:
        f["pca_linearity"] = f["pca_planarity"] = f["pca_scattering"] = nan
    if len(pts) and len(centers) >= 2:
        dist = np.linalg.norm(pts[:, None, :] - centers[None, :: max(1, len(centers) // 16), :], axis=-1)
        span = float(np.max(np.linalg.norm(centers[:, None] - centers[None], axis=-1)))
        f["baseline_ratio"] = span / float(np.median(dist)) if np.median(dist) > 0 else nan
    else:
        f["baseline_ratio"] = nan
    f["track_length_mean"] = float(np.mean(track_lengths)) if track_lengths is not None and len(track_lengths) else nan
    f["reproj_error_mean"] = float(np.mean(reproj_errors)) if reproj_errors is not None and len(reproj_errors) else nan
    return f
