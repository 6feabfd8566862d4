"""Small camera-geometry helpers shared by stages, ground-truth readers and evaluation.

Conventions: ``cam_from_world`` is a (3, 4) or (N, 3, 4) matrix [R | t] mapping world points to the
camera frame, OpenCV axes (x right, y down, z forward). ``K`` is (3, 3) in pixels with pixel centres at
integer coordinates. Angles are in degrees unless a name says otherwise.
"""

from __future__ import annotations

import numpy as np

# One implementation of these lives in ``classifiers`` (which may not import ``stages``); re-exported here.
from classifiers.geometry import camera_centers, project, unproject_depth

__all__ = [
    "GL_TO_CV",
    "angle_between_deg",
    "camera_centers",
    "invert_pose",
    "project",
    "relative_pose",
    "rotation_angle_deg",
    "scale_intrinsics",
    "to_homogeneous",
    "umeyama_sim3",
    "unproject_depth",
]

#: Converts OpenGL/NeRF camera axes (x right, y up, z backward) to OpenCV axes and back.
GL_TO_CV = np.diag([1.0, -1.0, -1.0])


def to_homogeneous(cam_from_world: np.ndarray) -> np.ndarray:
    """(..., 3, 4) -> (..., 4, 4)."""
    m = np.asarray(cam_from_world, dtype=np.float64)
    out = np.zeros((*m.shape[:-2], 4, 4))
    out[..., :3, :4] = m[..., :3, :4]
    out[..., 3, 3] = 1.0
    return out


def invert_pose(pose: np.ndarray) -> np.ndarray:
    """Invert a rigid (..., 3, 4) transform: cam_from_world <-> world_from_cam."""
    pose = np.asarray(pose, dtype=np.float64)
    r = pose[..., :3, :3]
    t = pose[..., :3, 3:]
    rt = np.swapaxes(r, -1, -2)
    return np.concatenate([rt, -rt @ t], axis=-1)


def rotation_angle_deg(r: np.ndarray) -> np.ndarray:
    """Geodesic angle of rotation matrices (..., 3, 3), in degrees, numerically safe near 0 and 180."""
    r = np.asarray(r, dtype=np.float64)
    cos = (np.trace(r, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def angle_between_deg(a: np.ndarray, b: np.ndarray, eps: float = 1e-15) -> np.ndarray:
    """Angle between vectors (..., 3), degrees; 0/0 (a zero vector) gives 0 only if both are zero."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    na = np.linalg.norm(a, axis=-1)
    nb = np.linalg.norm(b, axis=-1)
    cos = np.sum(a * b, axis=-1) / np.maximum(na * nb, eps)
    ang = np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))
    both_zero = (na < eps) & (nb < eps)
    one_zero = (na < eps) ^ (nb < eps)
    return np.where(both_zero, 0.0, np.where(one_zero, 90.0, ang))


def relative_pose(cam_from_world_i: np.ndarray, cam_from_world_j: np.ndarray) -> np.ndarray:
    """cam_j_from_cam_i = T_j @ T_i^-1, as (…, 3, 4)."""
    return (to_homogeneous(cam_from_world_j) @ to_homogeneous(invert_pose(cam_from_world_i)))[..., :3, :]


def scale_intrinsics(k: np.ndarray, sx: float, sy: float | None = None) -> np.ndarray:
    """Intrinsics for an image resized by (sx, sy), pixel-centre convention: c' = (c + 0.5) s - 0.5."""
    sy = sx if sy is None else sy
    k = np.array(k, dtype=np.float64)
    k[..., 0, 0] *= sx
    k[..., 0, 1] *= sx
    k[..., 1, 1] *= sy
    k[..., 0, 2] = (k[..., 0, 2] + 0.5) * sx - 0.5
    k[..., 1, 2] = (k[..., 1, 2] + 0.5) * sy - 0.5
    return k


def umeyama_sim3(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity with dst ≈ s R src + t, for (M, 3) point sets (M >= 3, or 2 for scale
    and translation only). Returns (s, R, t)."""
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    mu_s, mu_d = src.mean(0), dst.mean(0)
    xs, xd = src - mu_s, dst - mu_d
    var_s = (xs**2).sum() / len(src)
    cov = xd.T @ xs / len(src)
    u, d, vt = np.linalg.svd(cov)
    sign = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        sign[2, 2] = -1.0
    r = u @ sign @ vt
    s = float(np.trace(np.diag(d) @ sign) / var_s) if var_s > 0 else 1.0
    t = mu_d - s * r @ mu_s
    return s, r, t
