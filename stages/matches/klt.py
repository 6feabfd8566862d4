"""KLT backend (OpenCV pyramidal Lucas-Kanade) for videos: tracks corners frame to frame with a
forward-backward check and re-seeds new corners where tracks are sparse.

Frame-to-frame tracking drifts: each step's sub-pixel error adds up along a track, and COLMAP, which chains
the (f, f+1) matches into one track, then triangulates a point from observations that wander. Each tracked
position is therefore re-aligned against the track's first frame (its anchor: LK from the anchor patch,
started at the chained position, fine pyramid levels only); a track whose anchor alignment fails or moves
the point by more than ``anchor_threshold`` px ends there.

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
    (px) for the forward-backward round trip, LK ``window`` (px) and pyramid ``levels``; ``anchor_threshold``
    (px): largest correction of the re-alignment against the track's first frame (0 = no re-alignment)."""

    max_corners: int = 1500
    min_distance: int = 8
    fb_threshold: float = 1.0
    window: int = 21
    levels: int = 3
    quality: float = 0.005
    anchor_threshold: float = 0.5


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
    # per current point (LK convention, pixel centres at integers): the frame it was seeded in and its
    # position there
    anchor_frame = np.zeros(len(cur), np.int64)
    anchor_xy = cur.reshape(-1, 2).copy()
    for f in range(n):
        if f > 0:
            prev = keypoints[f - 1]
            if len(prev):
                nxt, st, _ = cv2.calcOpticalFlowPyrLK(grays[f - 1], grays[f], prev - 0.5, None, **lk)
                back, st2, _ = cv2.calcOpticalFlowPyrLK(grays[f], grays[f - 1], nxt, None, **lk)
                fb = np.linalg.norm(back - (prev - 0.5), axis=1)
                h, w = grays[f].shape
                ok = (st[:, 0] == 1) & (st2[:, 0] == 1) & (fb < params.fb_threshold)
                if params.anchor_threshold > 0:
                    nxt, ok = _realign(grays, f, nxt, ok, anchor_frame, anchor_xy, params, lk)
                ok &= (nxt[:, 0] >= 0) & (nxt[:, 1] >= 0) & (nxt[:, 0] < w - 1) & (nxt[:, 1] < h - 1)
                if masks[f] is not None:
                    u = np.clip(nxt[:, 0].astype(np.int64), 0, w - 1)
                    v = np.clip(nxt[:, 1].astype(np.int64), 0, h - 1)
                    ok &= ~masks[f][v, u]
                idx = np.nonzero(ok)[0]
                tracked = nxt[idx].astype(np.float32)
                matches[(f - 1, f)] = np.stack([idx, np.arange(len(idx))], axis=1).astype(np.int32)
            else:
                idx = np.zeros(0, np.int64)
                tracked = np.zeros((0, 2), np.float32)
            seeds = _seed(grays[f], tracked, params, masks[f])
            cur = np.concatenate([tracked, seeds])
            anchor_frame = np.concatenate([anchor_frame[idx], np.full(len(seeds), f)])
            anchor_xy = np.concatenate([anchor_xy[idx], seeds]).astype(np.float32)
        else:
            cur = cur.reshape(-1, 2)
        keypoints.append((cur + 0.5).astype(np.float32))
    return BackendOutput("klt", keypoints, matches)


def _realign(
    grays: Sequence[np.ndarray],
    f: int,
    nxt: np.ndarray,
    ok: np.ndarray,
    anchor_frame: np.ndarray,
    anchor_xy: np.ndarray,
    params: KltParams,
    lk: dict,
) -> tuple[np.ndarray, np.ndarray]:
    """Re-align the (K, 2) chained positions ``nxt`` in frame ``f`` against each track's anchor frame (tracks
    seeded in f - 1 are already aligned to theirs). Returns the corrected positions and the updated ``ok``."""
    nxt = nxt.copy()
    ok = ok.copy()
    fine = {**lk, "maxLevel": 1, "flags": cv2.OPTFLOW_USE_INITIAL_FLOW}
    for a in np.unique(anchor_frame[ok]):
        if a >= f - 1:
            continue
        sel = np.nonzero(ok & (anchor_frame == a))[0]
        guess = nxt[sel].reshape(-1, 1, 2).astype(np.float32).copy()
        src = anchor_xy[sel].reshape(-1, 1, 2).astype(np.float32)
        ref, st, _ = cv2.calcOpticalFlowPyrLK(grays[a], grays[f], src, guess, **fine)
        ref = ref.reshape(-1, 2)
        good = (st[:, 0] == 1) & (np.linalg.norm(ref - nxt[sel], axis=1) < params.anchor_threshold)
        nxt[sel[good]] = ref[good]
        ok[sel[~good]] = False
    return nxt, ok
