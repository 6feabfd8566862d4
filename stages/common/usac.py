"""OpenCV's USAC MAGSAC++ estimators, with a classical RANSAC fallback where USAC fails internally.

OpenCV 5.1's USAC pipeline can fail one of its own assertions (``!model.empty()`` in
``setModelParameters``) instead of returning a model: 633 matches between two consecutive frames of a
200-frame synthetic orbit (3 px median motion) did so for every RNG seed, which failed the whole clip's
matches stage. The same call with classical RANSAC finds 627 inliers. Every estimate here returns what
OpenCV returns, ``(model or None, mask or None)``; a USAC failure is logged at debug level and answered by
the RANSAC estimate, so one awkward pair never costs a clip.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

log = logging.getLogger(__name__)


def find_fundamental(
    p1: np.ndarray, p2: np.ndarray, threshold_px: float, confidence: float = 0.999, max_iters: int = 2000
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Fundamental matrix (3, 3) (x2^T F x1 = 0) and (N, 1) uint8 inlier mask of (N, 2) points p1 <-> p2."""
    try:
        return cv2.findFundamentalMat(p1, p2, cv2.USAC_MAGSAC, threshold_px, confidence, max_iters)
    except cv2.error as exc:
        log.debug("USAC fundamental matrix failed on %d points (%s); using RANSAC", len(p1), exc)
        return cv2.findFundamentalMat(p1, p2, cv2.FM_RANSAC, threshold_px, confidence, max_iters)


def find_homography(
    p1: np.ndarray, p2: np.ndarray, threshold_px: float, confidence: float = 0.999, max_iters: int = 2000
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Homography (3, 3) mapping p1 to p2 and (N, 1) uint8 inlier mask."""
    try:
        return cv2.findHomography(p1, p2, cv2.USAC_MAGSAC, threshold_px, None, max_iters, confidence)
    except cv2.error as exc:
        log.debug("USAC homography failed on %d points (%s); using RANSAC", len(p1), exc)
        return cv2.findHomography(p1, p2, cv2.RANSAC, threshold_px, None, max_iters, confidence)


def find_essential(
    x1: np.ndarray, x2: np.ndarray, k: np.ndarray, threshold_px: float, confidence: float = 0.999
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """Essential matrix (3, 3), or several stacked (3k, 3), and (N, 1) uint8 inlier mask of (N, 2) pixel
    points under the (3, 3) intrinsics ``k`` (``k`` = identity: normalised coordinates, threshold in the
    same units)."""
    try:
        return cv2.findEssentialMat(x1, x2, k, cv2.USAC_MAGSAC, confidence, threshold_px)
    except cv2.error as exc:
        log.debug("USAC essential matrix failed on %d points (%s); using RANSAC", len(x1), exc)
        return cv2.findEssentialMat(x1, x2, k, cv2.RANSAC, confidence, threshold_px)
