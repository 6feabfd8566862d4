"""Geometric verification of putative matches with OpenCV's USAC estimators.

A pair keeps the inliers of a fundamental matrix (MAGSAC++); a homography fitted to the same matches says
whether the pair is planar or a pure rotation (``h_ratio`` = homography inliers / fundamental inliers, the
quantity COLMAP thresholds for its PLANAR_OR_PANORAMIC configuration).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.common.usac import find_fundamental, find_homography


@dataclass(frozen=True)
class VerifyParams:
    """``max_error``: epipolar/transfer threshold in pixels; ``confidence`` of RANSAC; ``min_inliers`` for a pair
    to count as verified; ``max_iters`` of USAC."""

    max_error: float = 1.5
    confidence: float = 0.9999
    min_inliers: int = 20
    max_iters: int = 2000


@dataclass
class TwoView:
    """Verification result of one pair: ``inliers`` (M,) bool over the putative matches, ``F`` (3, 3) or None,
    ``h_ratio`` in [0, 1+] (see module doc)."""

    inliers: np.ndarray
    F: np.ndarray | None
    h_ratio: float

    @property
    def n_inliers(self) -> int:
        return int(self.inliers.sum())


def verify_pair(p1: np.ndarray, p2: np.ndarray, params: VerifyParams) -> TwoView:
    """Verify (M, 2) matched pixel coordinates ``p1`` ↔ ``p2``."""
    m = len(p1)
    none = TwoView(np.zeros(m, bool), None, 0.0)
    if m < max(params.min_inliers, 8):
        return none
    f, mask = find_fundamental(
        p1.astype(np.float64), p2.astype(np.float64), params.max_error, params.confidence, params.max_iters
    )
    if f is None or mask is None or f.shape != (3, 3):
        return none
    inl = mask.ravel().astype(bool)
    if inl.sum() < params.min_inliers:
        return TwoView(np.zeros(m, bool), None, 0.0)
    _, hmask = find_homography(p1, p2, params.max_error * 2, params.confidence, params.max_iters)
    h_in = 0 if hmask is None else int(hmask.ravel().sum())
    return TwoView(inl, f, h_in / max(int(inl.sum()), 1))


def epipolar_inliers(f: np.ndarray, p1: np.ndarray, p2: np.ndarray, max_error: float) -> np.ndarray:
    """(M,) bool: matches whose symmetric point-to-epipolar-line distance under ``f`` (x2^T F x1 = 0) is below
    ``max_error`` pixels in both images."""
    if len(p1) == 0:
        return np.zeros(0, bool)
    x1 = np.c_[p1, np.ones(len(p1))]
    x2 = np.c_[p2, np.ones(len(p2))]
    l2 = x1 @ f.T  # lines in image 2
    l1 = x2 @ f  # lines in image 1
    alg = np.abs(np.sum(l2 * x2, axis=1))
    d2 = alg / np.maximum(np.linalg.norm(l2[:, :2], axis=1), 1e-12)
    d1 = alg / np.maximum(np.linalg.norm(l1[:, :2], axis=1), 1e-12)
    return (d1 < max_error) & (d2 < max_error)
