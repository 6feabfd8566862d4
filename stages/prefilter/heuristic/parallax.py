"""Parallax: does the camera translate, or only stay put / rotate / zoom?

Shi-Tomasi corners are tracked with pyramidal KLT (forward-backward checked) from an anchor frame for up to
``span`` frames. For each anchor and its last frame:

- ``motion``: median displacement of the tracked points (about 0 for a stationary camera, whatever moves in
  front of it). Each cell of a 4 x 4 grid counts once (the median over cells of each cell's median): the
  points that survive a whole span pile up on whatever stays put, such as a burned-in logo full of corners;
- ``parallax``: the 80th percentile of the transfer errors of the best homography (least median of squares)
  on the points a fundamental matrix (USAC MAGSAC) explains. A rotating or zooming camera, or a planar
  scene, is a homography (parallax ~ tracking noise); translation in front of depth is not.

Clip scores are medians over anchors, as fractions of the image diagonal. A photo collection has no motion
for KLT to follow: :func:`matched_parallax_scores` measures both on SIFT matches between photos instead.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from stages.common.usac import find_fundamental
from stages.prefilter.heuristic.cuts import match_features, sift_features

_LK = {"winSize": (21, 21), "maxLevel": 3, "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)}


@dataclass(frozen=True)
class ParallaxScores:
    motion: float  # median over anchors of the median point displacement / diagonal
    parallax: float  # median over anchors of the p80 LMedS-homography residual on F-inliers / diagonal
    n_pairs: int  # anchors that kept enough tracks


def track(gray: Sequence[np.ndarray], start: int, span: int, *, min_points: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Track corners of ``gray[start]`` through the next frames; (p0, p1) (M, 2) float32 at the last
    frame reached (stops early when fewer than ``min_points`` survive; empty when not even the next frame
    keeps that many)."""
    p0 = cv2.goodFeaturesToTrack(gray[start], maxCorners=800, qualityLevel=0.01, minDistance=5, blockSize=5)
    if p0 is None:
        return np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32)
    p0 = p0.reshape(-1, 2)
    cur, keep = p0.copy(), np.ones(len(p0), bool)
    # nothing followed into the next frame: no pair (not a zero-motion pair, which reads as a still camera)
    best = (np.zeros((0, 2), np.float32), np.zeros((0, 2), np.float32))
    for j in range(start + 1, min(start + span + 1, len(gray))):
        nxt, st, _ = cv2.calcOpticalFlowPyrLK(gray[j - 1], gray[j], cur.reshape(-1, 1, 2), None, **_LK)
        back, st2, _ = cv2.calcOpticalFlowPyrLK(gray[j], gray[j - 1], nxt, None, **_LK)
        nxt, back = nxt.reshape(-1, 2), back.reshape(-1, 2)
        ok = (st.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm(back - cur, axis=1) < 1.0)
        keep &= ok
        if keep.sum() < min_points:
            break
        cur = nxt
        best = (p0[keep], cur[keep])
    return best


def cell_balanced_median(points: np.ndarray, values: np.ndarray, size: tuple[int, int], cells: int = 4) -> float:
    """Median over the occupied cells of a ``cells`` x ``cells`` grid over an image of ``size`` = (w, h)
    of the median of ``values`` (M,) at ``points`` (M, 2) pixels in each cell."""
    w, h = size
    cx = np.clip((points[:, 0] * cells / w).astype(int), 0, cells - 1)
    cy = np.clip((points[:, 1] * cells / h).astype(int), 0, cells - 1)
    key = cy * cells + cx
    return float(np.median([np.median(values[key == k]) for k in np.unique(key)]))


def pair_parallax(
    p0: np.ndarray, p1: np.ndarray, threshold_px: float, size: tuple[int, int], percentile: float = 80.0
) -> tuple[float, float]:
    """(cell-balanced median displacement, ``percentile`` of the LMedS-homography residuals on F-inliers),
    pixels; ``size`` = (w, h) of the image."""
    if len(p0) == 0:
        return 0.0, 0.0
    motion = cell_balanced_median(p0, np.linalg.norm(p1 - p0, axis=1), size)
    if len(p0) < 15 or motion < 1e-6:
        return motion, 0.0
    F, inl = find_fundamental(p0, p1, threshold_px)
    if F is None or inl is None or inl.sum() < 12:
        return motion, 0.0
    q0, q1 = p0[inl.ravel() == 1], p1[inl.ravel() == 1]
    H, _ = cv2.findHomography(q0, q1, cv2.LMEDS)
    if H is None:
        return motion, 0.0
    pred = cv2.perspectiveTransform(q0.reshape(-1, 1, 2).astype(np.float64), H).reshape(-1, 2)
    return motion, float(np.percentile(np.linalg.norm(pred - q1, axis=1), percentile))


def parallax_scores(
    gray: Sequence[np.ndarray], *, span: int, anchors: int, threshold_px: float = 1.0
) -> ParallaxScores:
    """Scores over up to ``anchors`` evenly spread anchor frames of (h, w) uint8 grey frames."""
    n = len(gray)
    if n < 2:
        return ParallaxScores(0.0, 0.0, 0)
    diag = float(np.hypot(*gray[0].shape[:2]))
    starts = sorted({round(i * (n - 2) / max(anchors - 1, 1)) for i in range(anchors)}) if n > 2 else [0]
    motions, parallaxes = [], []
    for s in starts:
        p0, p1 = track(gray, s, span)
        if len(p0) < 15:
            continue
        m, p = pair_parallax(p0, p1, threshold_px, (gray[0].shape[1], gray[0].shape[0]))
        motions.append(m / diag)
        parallaxes.append(p / diag)
    if not motions:
        return ParallaxScores(0.0, 0.0, 0)
    return ParallaxScores(float(np.median(motions)), float(np.median(parallaxes)), len(motions))


def matched_parallax_scores(
    gray: Sequence[np.ndarray], *, anchors: int, threshold_px: float = 1.0, reach: int = 3
) -> ParallaxScores:
    """:class:`ParallaxScores` from SIFT matches, for up to ``anchors`` evenly spread anchor frames of (h, w)
    uint8 grey frames (sizes may differ; units: the diagonal of the anchor frame). Each anchor is paired with
    whichever of the next ``reach`` frames it matches best (photos of a collection need not overlap with the
    next one); an anchor with fewer than 15 matches that a fundamental matrix explains does not count."""
    n = len(gray)
    if n < 2:
        return ParallaxScores(0.0, 0.0, 0)
    starts = sorted({round(i * (n - 2) / max(anchors - 1, 1)) for i in range(anchors)}) if n > 2 else [0]
    feats: dict[int, tuple[np.ndarray, np.ndarray | None]] = {}

    def features(k: int) -> tuple[np.ndarray, np.ndarray | None]:
        if k not in feats:
            feats[k] = sift_features(gray[k])
        return feats[k]

    def verified(a: int, b: int) -> tuple[np.ndarray, np.ndarray]:
        """The fundamental-matrix inliers among the matches of frames a and b (photos that share no scene
        have a few chance matches and no F)."""
        p0, p1 = match_features(features(a), features(b))
        if len(p0) < 15:
            return p0[:0], p1[:0]
        F, inl = find_fundamental(p0, p1, threshold_px)
        keep = inl.ravel() == 1 if F is not None and inl is not None else np.zeros(len(p0), bool)
        return p0[keep], p1[keep]

    motions, parallaxes = [], []
    for s in starts:
        p0, p1 = max((verified(s, t) for t in range(s + 1, min(s + 1 + reach, n))), key=lambda c: len(c[0]))
        if len(p0) < 15:
            continue
        h, w = gray[s].shape[:2]
        m, p = pair_parallax(p0, p1, threshold_px, (w, h))
        motions.append(m / float(np.hypot(h, w)))
        parallaxes.append(p / float(np.hypot(h, w)))
    if not motions:
        return ParallaxScores(0.0, 0.0, 0)
    return ParallaxScores(float(np.median(motions)), float(np.median(parallaxes)), len(motions))
