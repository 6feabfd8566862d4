"""Dense optical flow and the dominant (camera) motion between two frames.

Flow is OpenCV's DIS (fast preset variants); the camera motion is the clip's robust two-view geometry
fitted to flow correspondences: identity when the background does not move, a homography when one
explains the scene (rotation, zoom, far or planar scene), otherwise a fundamental matrix. The residual
of a pixel is how far its flow is from what that geometry allows: |f| (identity), transfer error
(homography) or Sampson distance (fundamental), in pixels.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from stages.common.usac import find_essential, find_fundamental

_DIS: dict[int, cv2.DISOpticalFlow] = {}


def dis_flow(a: np.ndarray, b: np.ndarray, preset: int = cv2.DISOPTICAL_FLOW_PRESET_FAST) -> np.ndarray:
    """Flow (H, W, 2) float32 in pixels from grey uint8 ``a`` to ``b``: a(x) ~ b(x + f(x))."""
    dis = _DIS.get(preset)
    if dis is None:
        dis = _DIS[preset] = cv2.DISOpticalFlow_create(preset)
    return dis.calc(a, b, None)


def warp_back(b: np.ndarray, flow: np.ndarray) -> np.ndarray:
    """``b`` sampled at x + flow(x): ``a`` reconstructed from ``b`` (same shape as ``b``)."""
    h, w = flow.shape[:2]
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    return cv2.remap(b, xs + flow[..., 0], ys + flow[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)


@dataclass(frozen=True)
class Geometry:
    """The camera motion of one frame pair: ``kind`` 'identity' | 'homography' | 'fundamental'."""

    kind: str
    matrix: np.ndarray  # (3, 3)
    background_px: float  # median |flow| of the correspondences, pixels
    inlier_ratio: float  # of the chosen model


def fit_geometry(
    flow: np.ndarray,
    *,
    step: int = 6,
    static_px: float = 0.4,
    threshold_px: float = 1.0,
    homography_ratio: float = 0.9,
    focal_frac: float | None = 0.8,
) -> Geometry:
    """Fit the dominant motion to flow correspondences on a ``step``-pixel grid.

    Identity when the median |flow| is below ``static_px``; a homography when its RANSAC inliers (at
    ``threshold_px``) are at least ``homography_ratio`` of the fundamental matrix's; the fundamental
    matrix otherwise. With ``focal_frac`` the fundamental matrix comes from an essential matrix (USAC
    MAGSAC) under a guessed pinhole (focal = focal_frac x the longest side, principal point at the centre):
    5 degrees of freedom instead of 7, which keeps a scene made of few planes (ground, far walls) from
    letting the fundamental matrix absorb independently moving objects. None: plain fundamental matrix.
    """
    h, w = flow.shape[:2]
    ys, xs = np.mgrid[step // 2 : h : step, step // 2 : w : step]
    p0 = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float64)
    p1 = p0 + flow[ys.ravel(), xs.ravel()].astype(np.float64)
    mag = float(np.median(np.linalg.norm(p1 - p0, axis=1)))
    if mag < static_px or len(p0) < 16:
        return Geometry("identity", np.eye(3), mag, 1.0)
    H, hin = cv2.findHomography(p0, p1, cv2.RANSAC, threshold_px)
    if focal_frac is not None:
        f = focal_frac * max(h, w)
        K = np.array([[f, 0, (w - 1) / 2], [0, f, (h - 1) / 2], [0, 0, 1.0]])
        E, fin = find_essential(p0, p1, K, threshold_px)
        Ki = np.linalg.inv(K)
        F = Ki.T @ E[:3] @ Ki if E is not None and E.shape[0] >= 3 else None
    else:
        F, fin = find_fundamental(p0, p1, threshold_px)
    h_ratio = float(hin.mean()) if hin is not None else 0.0
    f_ratio = float(fin.mean()) if fin is not None and F is not None and F.shape == (3, 3) else 0.0
    if H is not None and h_ratio >= homography_ratio * f_ratio:
        return Geometry("homography", H, mag, h_ratio)
    return Geometry("fundamental", F, mag, f_ratio)


def residual(flow: np.ndarray, geom: Geometry) -> np.ndarray:
    """Per-pixel disagreement (H, W) float32, pixels, of ``flow`` with the camera motion ``geom``."""
    h, w = flow.shape[:2]
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    x1, y1 = xs + flow[..., 0], ys + flow[..., 1]
    if geom.kind == "identity":
        return np.hypot(flow[..., 0], flow[..., 1]).astype(np.float32)
    M = geom.matrix
    if geom.kind == "homography":
        z = M[2, 0] * xs + M[2, 1] * ys + M[2, 2]
        u = (M[0, 0] * xs + M[0, 1] * ys + M[0, 2]) / z
        v = (M[1, 0] * xs + M[1, 1] * ys + M[1, 2]) / z
        return np.hypot(u - x1, v - y1).astype(np.float32)
    # Sampson distance of (x, x1) to F
    Fx0 = M[0, 0] * xs + M[0, 1] * ys + M[0, 2]
    Fx1 = M[1, 0] * xs + M[1, 1] * ys + M[1, 2]
    Fx2 = M[2, 0] * xs + M[2, 1] * ys + M[2, 2]
    Ft0 = M[0, 0] * x1 + M[1, 0] * y1 + M[2, 0]
    Ft1 = M[0, 1] * x1 + M[1, 1] * y1 + M[2, 1]
    e = x1 * Fx0 + y1 * Fx1 + Fx2
    den = Fx0**2 + Fx1**2 + Ft0**2 + Ft1**2
    return (np.abs(e) / np.sqrt(np.maximum(den, 1e-12))).astype(np.float32)
