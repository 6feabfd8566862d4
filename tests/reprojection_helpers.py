"""Depth reprojection between two frames, for checking a reader's camera conventions numerically.

Pixel (col, row) of a frame sits at (col + c, row + c) in its intrinsics' coordinates, ``c`` the reader's
pixel-centre offset (0.5 for vggt-omega files, 0 for our in-memory scenes). A valid pixel of frame i is
lifted with its depth, projected into frame j, lifted again with frame j's depth interpolated there
(bilinear in inverse depth, exact on planes) and projected back into frame i; the error is the distance
in pixels between where it started and where it lands.
"""

from __future__ import annotations

import numpy as np

SMOOTH = 0.01  # relative depth spread of the 4 neighbours (and projected vs looked-up depth) kept as one surface


def _lift(uv: np.ndarray, z: np.ndarray, k: np.ndarray, cam: np.ndarray) -> np.ndarray:
    rays = np.column_stack([uv, np.ones(len(uv))]) @ np.linalg.inv(k).T
    return (rays * z[:, None] - cam[:, 3]) @ cam[:, :3]


def _project(x: np.ndarray, k: np.ndarray, cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    xc = x @ cam[:, :3].T + cam[:, 3]
    p = xc @ k.T
    return p[:, :2] / p[:, 2:], xc[:, 2]


def reprojection_errors_px(
    depth_i: np.ndarray, k_i: np.ndarray, cam_i: np.ndarray,
    depth_j: np.ndarray, k_j: np.ndarray, cam_j: np.ndarray, center: float,
) -> np.ndarray:  # fmt: skip
    """Round-trip errors (pixels) of the valid pixels of frame i that land on one smooth, unoccluded
    surface of frame j. Depths (H, W) with 0 = invalid; ``k`` (3, 3); ``cam`` (3, 4) OpenCV
    camera-from-world."""
    k_i, k_j, cam_i, cam_j = (np.asarray(a, dtype=np.float64) for a in (k_i, k_j, cam_i, cam_j))
    rows, cols = np.nonzero(depth_i > 0)
    uv = np.column_stack([cols, rows]).astype(np.float64) + center
    world = _lift(uv, depth_i[rows, cols].astype(np.float64), k_i, cam_i)
    q, z_proj = _project(world, k_j, cam_j)
    g = q - center  # fractional pixel index in frame j
    h, w = depth_j.shape
    x0, y0 = np.floor(g[:, 0]).astype(int), np.floor(g[:, 1]).astype(int)
    inside = (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h) & (z_proj > 0)
    x0, y0, g, q, uv, z_proj = x0[inside], y0[inside], g[inside], q[inside], uv[inside], z_proj[inside]
    quad = np.stack([depth_j[y0, x0], depth_j[y0, x0 + 1], depth_j[y0 + 1, x0], depth_j[y0 + 1, x0 + 1]], 1)
    quad = quad.astype(np.float64)
    ok = np.all(quad > 0, axis=1)
    ok &= (quad.max(1) - quad.min(1)) <= SMOOTH * np.where(ok, quad.min(1), 1.0)
    fx, fy = g[:, 0] - x0, g[:, 1] - y0
    inv = 1.0 / np.where(quad > 0, quad, 1.0)
    inv_z = (inv[:, 0] * (1 - fx) + inv[:, 1] * fx) * (1 - fy) + (inv[:, 2] * (1 - fx) + inv[:, 3] * fx) * fy
    z_j = 1.0 / inv_z
    ok &= np.abs(z_j - z_proj) <= SMOOTH * z_j
    back, _ = _project(_lift(q[ok], z_j[ok], k_j, cam_j), k_i, cam_i)
    return np.linalg.norm(back - uv[ok], axis=1)
