"""Camera helpers the feature code needs; ``stages.common.geometry`` re-exports them (``classifiers`` sits
below ``stages`` and may not import it).

``cam_from_world`` is (3, 4) or (N, 3, 4) [R | t], OpenCV axes (x right, y down, z forward); ``k`` is
(3, 3) pixels with pixel centres at integer coordinates.
"""

from __future__ import annotations

import numpy as np

__all__ = ["camera_centers", "project", "unproject_depth"]


def camera_centers(cam_from_world: np.ndarray) -> np.ndarray:
    """(N, 3, 4) -> (N, 3) camera centres in world coordinates, c = -R^T t."""
    p = np.asarray(cam_from_world, dtype=np.float64)
    return -np.einsum("...ji,...j->...i", p[..., :3, :3], p[..., :3, 3])


def project(k: np.ndarray, cam_from_world: np.ndarray, points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Project (M, 3) world points; returns (M, 2) pixels and (M,) z-depth in the camera frame."""
    pc = points_world @ cam_from_world[:3, :3].T + cam_from_world[:3, 3]
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc[:, :2] / z[:, None]) @ k[:2, :2].T + k[:2, 2]
    return uv, z


def unproject_depth(k: np.ndarray, cam_from_world: np.ndarray, depth: np.ndarray) -> np.ndarray:
    """Back-project an (H, W) z-depth map to world points (H, W, 3); pixels with depth <= 0 get NaN."""
    h, w = depth.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(k).T
    pc = rays * depth[..., None]
    r, t = cam_from_world[:3, :3], cam_from_world[:3, 3]
    pw = (pc - t) @ r  # R^T (pc - t), row-vector form
    pw[~(depth > 0)] = np.nan
    return pw
