"""Dense-depth features: completeness, valid-mask fraction and multi-view depth consistency.

``depths`` (N, H, W) are z-depths along the optical axis in the units of the poses' translations
(0 or non-finite = invalid); ``masks`` (N, H, W) bool, true = valid; poses camera-from-world (N, 3, 4),
OpenCV axes; intrinsics (N, 3, 3) pixels.
"""

from __future__ import annotations

import numpy as np

from classifiers.geometry import project, unproject_depth

__all__ = ["depth_features"]


def _pairs(n: int, max_pairs: int) -> list[tuple[int, int]]:
    """Frame pairs (i, i + gap), gap about a tenth of the clip, at most ``max_pairs`` evenly spaced."""
    if n < 2:
        return []
    gap = max(1, round(n / 10))
    starts = np.arange(0, n - gap)
    if len(starts) > max_pairs:
        starts = starts[np.linspace(0, len(starts) - 1, max_pairs).round().astype(int)]
    return [(int(i), int(i) + gap) for i in starts]


def depth_features(
    cam_from_worlds: np.ndarray,
    intrinsics: np.ndarray,
    depths: np.ndarray,
    masks: np.ndarray | None = None,
    *,
    inlier_rel: float = 0.05,
    stride: int = 2,
    max_pairs: int = 12,
) -> dict[str, float]:
    """``depth_completeness``: mean over frames of the share of pixels with finite depth > 0.
    ``valid_fraction``: mean share of pixels with valid depth and a true mask (NaN without masks).
    ``depth_reproj_relerr``: pixels of frame i (every ``stride``-th, valid) back-projected and projected
    into frame j of the pairs (i, i + gap); median of |z_in_j - depth_j| / depth_j where frame j has a valid
    depth. ``depth_reproj_inlier``: share of those below ``inlier_rel``. Both NaN without such pixels.
    """
    d = np.asarray(depths, dtype=np.float64)
    ok = np.isfinite(d) & (d > 0)
    f = {"depth_completeness": float(ok.mean(axis=(1, 2)).mean())}
    valid = ok if masks is None else ok & np.asarray(masks, dtype=bool)
    f["valid_fraction"] = float(valid.mean(axis=(1, 2)).mean()) if masks is not None else float("nan")
    h, w = d.shape[1:]
    rels = []
    for i, j in _pairs(len(d), max_pairs):
        sub = np.zeros_like(valid[i])
        sub[::stride, ::stride] = True
        sel = valid[i] & sub
        if not sel.any():
            continue
        pts = unproject_depth(intrinsics[i], cam_from_worlds[i], np.where(valid[i], d[i], 0.0))[sel]
        uv, z = project(intrinsics[j], cam_from_worlds[j], pts)
        ui, vi = np.round(uv[:, 0]), np.round(uv[:, 1])
        inside = (z > 0) & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
        dj = np.zeros(len(pts))
        dj[inside] = np.where(valid[j], d[j], 0.0)[vi[inside].astype(int), ui[inside].astype(int)]
        hit = inside & (dj > 0)
        rels.append(np.abs(z[hit] - dj[hit]) / dj[hit])
    r = np.concatenate(rels) if rels else np.zeros(0)
    f["depth_reproj_relerr"] = float(np.median(r)) if len(r) else float("nan")
    f["depth_reproj_inlier"] = float((r < inlier_rel).mean()) if len(r) else float("nan")
    return f
