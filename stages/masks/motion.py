"""The ``motion`` mask backend: pixels whose flow the camera motion does not explain, plus people.

For frame i and each neighbour j in {i - gap, i + gap} (``gap`` chosen so the background moves about
``target_px``; the widest gap for a still camera): DIS flow i -> j, the pair's dominant geometry
(:func:`stages.prefilter.heuristic.flow.fit_geometry`: identity, homography, or an essential matrix
under a guessed pinhole), and the residual of every pixel (pixels). A pixel moves in that pair when its
residual exceeds ``residual_px + residual_rel * |median flow|`` and its flow passes the forward-backward
check (occlusions and flow failures are not motion). It is moving in frame i when it moves in both
pairs, then cleaned (:mod:`.cleanup`). Optionally OpenCV's HOG people detector adds boxes of people,
moving or not (they are movable).

Blind spot: an object moving along the epipolar lines of the camera's translation (e.g. walking
parallel to a sideways-moving camera) is indistinguishable from a static point at another depth over
two views; such movers are missed (see the ``grounding_dino`` backend for an appearance-based mask).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from stages.prefilter.heuristic.flow import dis_flow, fit_geometry, residual, warp_back


def pair_moving(
    a: np.ndarray,
    b: np.ndarray,
    *,
    residual_px: float,
    residual_rel: float,
    fb_px: float = 1.0,
    focal_frac: float | None = 0.8,
) -> tuple[np.ndarray, float]:
    """(h, w) bool pixels of grey ``a`` whose flow to ``b`` disagrees with the camera motion, and the
    pair's median background flow (pixels). Pixels failing the forward-backward flow check (occlusions,
    flow errors: |f_ab(x) + f_ba(x + f_ab(x))| > ``fb_px`` + 5 % of |f|) are not called moving."""
    flow = dis_flow(a, b)
    back = warp_back(dis_flow(b, a), flow)
    fb = np.hypot(flow[..., 0] + back[..., 0], flow[..., 1] + back[..., 1])
    reliable = fb <= fb_px + 0.05 * np.hypot(flow[..., 0], flow[..., 1])
    geom = fit_geometry(flow, focal_frac=focal_frac)
    r = residual(flow, geom)
    return (r > residual_px + residual_rel * geom.background_px) & reliable, geom.background_px


def choose_gap(gray: Sequence[np.ndarray], *, target_px: float, max_gap: int, static_px: float = 0.4) -> int:
    """Frame gap at which the background moves about ``target_px`` (median flow of consecutive pairs,
    sampled), between 1 and ``max_gap``: independent motion grows with the gap, flow noise much less."""
    n = len(gray)
    if n < 3:
        return 1
    idx = np.linspace(0, n - 2, min(5, n - 1)).round().astype(int)
    med = np.median([np.median(np.hypot(*dis_flow(gray[i], gray[i + 1]).reshape(-1, 2).T)) for i in idx])
    if med <= static_px:  # a still camera: the widest gap (only movers move)
        return max(1, min(max_gap, (n - 1) // 2))
    return int(np.clip(round(target_px / med), 1, min(max_gap, (n - 1) // 2 or 1)))


def raw_masks(
    gray: Sequence[np.ndarray],
    *,
    residual_px: float,
    residual_rel: float,
    target_px: float = 12.0,
    max_gap: int = 4,
    frames: Sequence[int] | None = None,
    focal_frac: float | None = 0.8,
) -> list[np.ndarray]:
    """Per frame (h, w) bool: moving in both pairs (i, i - gap) and (i, i + gap) (the one that exists
    at the ends), ``gap`` from :func:`choose_gap`. ``frames``: only these frame indices (default all)."""
    n = len(gray)
    if n < 2:
        return [np.zeros(g.shape, bool) for g in gray]
    gap = choose_gap(gray, target_px=target_px, max_gap=max_gap)
    out = []
    for i in range(n) if frames is None else frames:
        js = [j for j in (i - gap, i + gap) if 0 <= j < n] or [i + 1 if i + 1 < n else i - 1]
        witnesses = [
            pair_moving(gray[i], gray[j], residual_px=residual_px, residual_rel=residual_rel, focal_frac=focal_frac)[0]
            for j in js
        ]
        out.append(np.logical_and.reduce(witnesses))
    return out


_HOG: cv2.HOGDescriptor | None = None


def people_boxes(rgb: np.ndarray, *, min_weight: float, side: int = 400) -> list[tuple[int, int, int, int]]:
    """HOG (Dalal-Triggs) people boxes (x, y, w, h) in pixels of ``rgb`` with SVM score >= min_weight.

    The frame is resized to longest side ``side`` first (the detector window is 64x128 pixels, so people
    shorter than about a third of the frame height are missed); pyramid step 1.1.
    """
    global _HOG
    if _HOG is None:
        _HOG = cv2.HOGDescriptor()
        _HOG.setSVMDetector(cv2.HOGDescriptor_getDefaultPeopleDetector())
    scale = side / max(rgb.shape[:2])
    img = cv2.resize(rgb, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA if scale < 1 else cv2.INTER_LINEAR)
    boxes, weights = _HOG.detectMultiScale(img, winStride=(8, 8), padding=(8, 8), scale=1.1)
    out = []
    for (x, y, w, h), wt in zip(boxes, np.ravel(weights), strict=False):
        if wt >= min_weight:
            out.append((int(x / scale), int(y / scale), int(w / scale), int(h / scale)))
    return out
