"""Shot-cut candidates: a frame that the previous one cannot be warped into.

Score of a consecutive pair (a, b): the mean absolute grey difference (0-255) between ``a`` and ``b``
warped back onto ``a`` by dense flow, on a small blurred copy. Continuous footage, even with fast
motion, is explained by flow (a few grey levels); a cut is not (tens). A pair is a cut when its score is
at least ``min_score`` and ``ratio`` times the median score of the ``window`` pairs around it (so a
noisy or fast clip raises its own bar). Flow cannot follow large motion, so a candidate is only a
candidate: :mod:`.continuity` decides. The SIFT helpers here serve that test and the parallax measures.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from stages.ingest.media import probe, read_frames
from stages.prefilter.heuristic.flow import dis_flow, warp_back

log = logging.getLogger(__name__)


def pair_scores(gray: Sequence[np.ndarray]) -> np.ndarray:
    """(N-1,) flow-compensated residual (grey levels 0-255) of each consecutive pair of (h, w) uint8."""
    out = np.zeros(max(len(gray) - 1, 0))
    prev = None
    for i, g in enumerate(gray):
        g = cv2.GaussianBlur(g, (3, 3), 0)
        if prev is not None:
            flow = dis_flow(prev, g, cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
            back = warp_back(g, flow)
            out[i - 1] = float(np.abs(back.astype(np.float32) - prev.astype(np.float32)).mean())
        prev = g
    return out


def find_cuts(scores: np.ndarray, *, min_score: float, ratio: float, window: int) -> list[int]:
    """Indices i (first frame of a new shot; pair i-1 -> i) whose score passes both tests."""
    cuts = []
    for k, s in enumerate(scores):
        lo, hi = max(0, k - window), min(len(scores), k + window + 1)
        around = np.concatenate([scores[lo:k], scores[k + 1 : hi]])
        base = float(np.median(around)) if len(around) else 0.0
        if s >= min_score and s >= ratio * base:
            cuts.append(k + 1)
    return cuts


def dense_grey(
    source: str | Path, *, max_side: int, max_frames: int
) -> tuple[list[int], list[np.ndarray], list[np.ndarray]]:
    """Decode a video at small size: every frame, or an even stride when it has more than ``max_frames``.

    Returns (decoded-frame indices, grey uint8 frames, (18, 8) hue-saturation histograms summing to 1).
    """
    info = probe(source, count="packets")
    step = max(1, int(np.ceil(info.n_frames / max_frames)))
    idx = list(range(0, info.n_frames, step))
    frames, hists = [], []
    for _, f in read_frames(source, idx, max_side=max_side):
        frames.append(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY))
        hists.append(hs_histogram(f))
    idx = idx[: len(frames)]
    log.debug("dense pass of %s: %d frames at stride %d", source, len(frames), step)
    return idx, frames, hists


def hs_histogram(rgb: np.ndarray) -> np.ndarray:
    """(18, 8) float32 hue-saturation histogram of an RGB uint8 frame, summing to 1."""
    hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV)
    h = cv2.calcHist([hsv], [0, 1], None, [18, 8], [0, 180, 0, 256])
    return cv2.normalize(h, None, 1, 0, cv2.NORM_L1)


def score_margin(scores: np.ndarray, cuts: list[int], min_score: float) -> float:
    """Largest non-cut pair score / min_score (< 1: every continuous pair is below the bar)."""
    rest = np.delete(scores, [c - 1 for c in cuts]) if len(scores) else scores
    return float(rest.max() / min_score) if len(rest) else 0.0


def sift_features(gray: np.ndarray, n_features: int = 1000) -> tuple[np.ndarray, np.ndarray | None]:
    """SIFT keypoints (K, 2) float32 pixel positions and (K, 128) descriptors (None without features)."""
    kps, desc = cv2.SIFT_create(n_features).detectAndCompute(gray, None)
    return np.float32([k.pt for k in kps]).reshape(-1, 2), desc


def match_features(
    fa: tuple[np.ndarray, np.ndarray | None], fb: tuple[np.ndarray, np.ndarray | None], ratio: float = 0.8
) -> tuple[np.ndarray, np.ndarray]:
    """Matches (Lowe's ratio test) between two :func:`sift_features` results: (M, 2) float32 positions in
    the first frame and in the second; empty when either has fewer than 8 features."""
    (pa, da), (pb, db) = fa, fb
    empty = np.zeros((0, 2), np.float32)
    if da is None or db is None or len(pa) < 8 or len(pb) < 8:
        return empty, empty
    pairs = cv2.BFMatcher(cv2.NORM_L2).knnMatch(da, db, k=2)
    good = [m for m, *rest in pairs if rest and m.distance < ratio * rest[0].distance]
    if not good:
        return empty, empty
    return pa[[m.queryIdx for m in good]], pb[[m.trainIdx for m in good]]
