"""KLT backend (OpenCV pyramidal Lucas-Kanade) for videos: tracks corners frame to frame with a
forward-backward check and re-seeds new corners where tracks are sparse.

Every track that survives from frame f to f+1 contributes a match (f, f+1); COLMAP chains them into long tracks.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from stages.matches.features import BackendOutput, Pair


@dataclass(frozen=True)
class KltParams:
    """Tracker settings: ``max_corners`` per frame, ``min_distance`` between corners (px), ``fb_threshold``
    (px) for the forward-backward round trip, LK ``window`` (px) and pyramid ``levels``."""

    max_corners: int = 1500
    min_distance: int = 8
    fb_threshold: float = 1.0
    window: int = 21
    levels: int = 3
    quality: float = 0.005


def _seed(gray: np.ndarray, existing: np.ndarray, params: KltParams, mask: np.ndarray | None) -> np.ndarray:
    allowed = np.full(gray.shape, 255, np.uint8)
    if mask is not None:
        allowed[mask] = 0
    for x, y in existing.astype(np.int64):
        cv2.circle(allowed, (int(x), int(y)), params.min_distance, 0, -1)
    n = params.max_corners - len(existing)
    if n <= 0:
        return np.zeros((0, 2), np.float32)
    pts = cv2.goodFeaturesToTrack(gray, n, params.quality, params.min_distance, mask=allowed)
    return np.zeros((0, 2), np.float32) if pts is None else pts.reshape(-1, 2).astype(np.float32)


def track(
    grays: Sequence[np.ndarray], params: KltParams, masks: Sequence[np.ndarray | None] | None = None
) -> BackendOutput:
    """Track through (H, W) uint8 frames in order. Keypoints per frame are (K, 2) float32 in COLMAP pixel convention;
    matches link frame f to f+1. Points landing in a movable-object mask are dropped."""
    lk = {
        "winSize": (params.window, params.window),
        "maxLevel": params.levels,
        "criteria": (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01),
    }
    n = len(grays)
    masks = list(masks) if masks is not None else [None] * n
    keypoints: list[np.ndarray] = []
    matches: dict[Pair, np.ndarray] = {}
    cur = _seed(grays[0], np.zeros((0, 2), np.float32), params, masks[0])
    for f in range(n):
        if f > 0:
            prev = keypoints[f - 1]
            if len(prev):
                nxt, st, _ = cv2.calcOpticalFlowPyrLK(grays[f - 1], grays[f], prev - 0.5, None, **lk)
                back, st2, _ = cv2.calcOpticalFlowPyrLK(grays[f], grays[f - 1], nxt, None, **lk)
                fb = np.linalg.norm(back - (prev - 0.5), axis=1)
                h, w = grays[f].shape
                ok = (st[:, 0] == 1) & (st2[:, 0] == 1) & (fb < params.fb_threshold)
                ok &= (nxt[:, 0] >= 0) & (nxt[:, 1] >= 0) & (nxt[:, 0] < w - 1) & (nxt[:, 1] < h - 1)
                if masks[f] is not None:
                    u = np.clip(nxt[:, 0].astype(np.int64), 0, w - 1)
                    v = np.clip(nxt[:, 1].astype(np.int64), 0, h - 1)
                    ok &= ~masks[f][v, u]
                idx = np.nonzero(ok)[0]
                tracked = nxt[idx].astype(np.float32)
                matches[(f - 1, f)] = np.stack([idx, np.arange(len(idx))], axis=1).astype(np.int32)
            else:
                tracked = np.zeros((0, 2), np.float32)
            cur = np.concatenate([tracked, _seed(grays[f], tracked, params, masks[f])])
        else:
            cur = cur.reshape(-1, 2)
        keypoints.append((cur + 0.5).astype(np.float32))
    return BackendOutput("klt", keypoints, matches)
