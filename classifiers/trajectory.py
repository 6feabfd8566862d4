"""Camera-trajectory features of one reconstruction: smoothness, up-vector consistency, step statistics.

Inputs are camera-from-world poses ``cam_from_worlds`` (N, 3, 4), OpenCV axes (x right, y down, z
forward), and pinhole intrinsics (N, 3, 3) in pixels. Every feature is invariant to the gauge of the
reconstruction (a global similarity), because SfM fixes neither scale nor world orientation.
"""

from __future__ import annotations

import cv2
import numpy as np

from classifiers.geometry import camera_centers

__all__ = ["pca_shape", "trajectory_features"]


def pca_shape(points: np.ndarray) -> tuple[float, float, float]:
    """(linearity, planarity, scattering) of an (M, 3) point set from the eigenvalues v1 >= v2 >= v3 of
    its covariance: (v1 - v2) / v1, (v2 - v3) / v1, v3 / v1. Each in [0, 1]; they sum to 1."""
    p = np.asarray(points, dtype=np.float64)
    v = np.sort(np.linalg.eigvalsh(np.cov((p - p.mean(0)).T)))[::-1]
    v = np.maximum(v, 0.0)
    if v[0] <= 0:
        return float("nan"), float("nan"), float("nan")
    return float((v[0] - v[1]) / v[0]), float((v[1] - v[2]) / v[0]), float(v[2] / v[0])


def _angular_steps(r: np.ndarray) -> np.ndarray:
    """(N-1, 3) rotation vectors (radians) of the world-frame steps Q_i = R_{i+1}^T R_i between the
    cam-from-world rotations ``r`` (N, 3, 3): world_from_cam_{i+1} = Q_i world_from_cam_i. A camera
    turning at a constant rate about a fixed world axis has constant Q_i."""
    out = np.zeros((len(r) - 1, 3))
    for i in range(len(r) - 1):
        rvec, _ = cv2.Rodrigues(np.ascontiguousarray(r[i + 1].T @ r[i]))
        out[i] = rvec.ravel()
    return out


def trajectory_features(cam_from_worlds: np.ndarray, intrinsics: np.ndarray) -> dict[str, float]:
    """Features of a camera path (see :data:`classifiers.features.FEATURE_DOCS` for definitions).

    ``cam_from_worlds``: (N, 3, 4) camera-from-world, OpenCV axes. ``intrinsics``: (N, 3, 3), pixels,
    principal point near the image centre (the image width is taken as 2 (cx + 0.5)).
    Features that need more frames than given are NaN (smoothness needs N >= 3).
    """
    poses = np.asarray(cam_from_worlds, dtype=np.float64)
    ks = np.asarray(intrinsics, dtype=np.float64)
    n = len(poses)
    nan = float("nan")
    f: dict[str, float] = {"n_frames": float(n)}
    r = poses[:, :3, :3]
    c = camera_centers(poses)
    steps = np.linalg.norm(np.diff(c, axis=0), axis=1) if n >= 2 else np.zeros(0)
    mean_step = float(steps.mean()) if len(steps) else 0.0
    if mean_step <= 1e-9 * max(1.0, float(np.abs(c).max(initial=0.0))):
        mean_step = 0.0  # a camera that does not move: round-off, not a path
    if n >= 3 and mean_step > 0:
        acc = c[2:] - 2 * c[1:-1] + c[:-2]
        f["smooth_trans"] = float(np.mean(np.sum(acc**2, axis=1)) / mean_step**2)
    else:
        f["smooth_trans"] = 0.0 if n >= 3 else nan
    if n >= 3:
        w = _angular_steps(r)
        f["smooth_rot"] = float(np.degrees(1.0) ** 2 * np.mean(np.sum(np.diff(w, axis=0) ** 2, axis=1)))
    else:
        f["smooth_rot"] = nan
    if len(steps) and mean_step > 0:
        med = float(np.median(steps))
        f["step_cv"] = float(steps.std() / mean_step)
        f["step_max_ratio"] = float(steps.max() / med) if med > 0 else nan
    else:
        f["step_cv"], f["step_max_ratio"] = (0.0, 1.0) if len(steps) else (nan, nan)
    if n >= 2:
        rel = np.einsum("nji,njk->nik", r[:-1], r[1:])
        cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
        f["rot_step_max_deg"] = float(np.degrees(np.arccos(cos)).max())
    else:
        f["rot_step_max_deg"] = nan
    # The camera's up direction (-y in OpenCV axes) in world coordinates is -R^T e_y = -(row 1 of R).
    up = -r[:, 1, :]
    mean_up = up.mean(0)
    f["up_consistency"] = float(np.linalg.norm(mean_up))
    if np.linalg.norm(mean_up) > 0:
        cos = np.clip(up @ (mean_up / np.linalg.norm(mean_up)), -1, 1)
        f["up_spread_deg"] = float(np.degrees(np.arccos(cos)).mean())
    else:
        f["up_spread_deg"] = 180.0
    extent = float(np.linalg.norm(c - c.mean(0), axis=1).max()) if n else 0.0
    f["traj_linearity"] = pca_shape(c)[0] if n >= 3 and extent > 0 else nan
    fx = ks[:, 0, 0]
    width = 2 * (ks[:, 0, 2] + 0.5)
    f["fov_deg"] = float(np.degrees(2 * np.arctan(width / (2 * fx))).mean())
    f["focal_change"] = float((fx.max() - fx.min()) / np.median(fx))
    return f
