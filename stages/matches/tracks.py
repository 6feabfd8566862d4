"""Tracks from pairwise matches: union-find over (frame, keypoint) observations.

A track that holds two different keypoints of one frame is inconsistent (a wrong match somewhere) and is
counted separately; COLMAP drops such observations itself when it builds its correspondence graph.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stages.matches.features import Pair


@dataclass(frozen=True)
class TrackStats:
    """``n_tracks``: consistent tracks with >= 2 observations; ``mean_length``: their mean observation count;
    ``n_inconsistent``: tracks touching one frame twice; ``n_observations`` in consistent tracks."""

    n_tracks: int
    mean_length: float
    n_inconsistent: int
    n_observations: int


def _find(parent: np.ndarray, x: np.ndarray) -> np.ndarray:
    while True:
        p = parent[x]
        if np.array_equal(p, x):
            return x
        parent[x] = parent[p]
        x = parent[x]


def build_tracks(
    n_keypoints: Sequence[int], matches: dict[Pair, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, TrackStats]:
    """Returns (T,) observation frame indices, (T,) track ids (-1 = unmatched) over all keypoints, concatenated per
    frame, and the statistics."""
    offsets = np.concatenate([[0], np.cumsum(n_keypoints)]).astype(np.int64)
    total = int(offsets[-1])
    parent = np.arange(total, dtype=np.int64)
    for (i, j), m in matches.items():
        if not len(m):
            continue
        a = offsets[i] + m[:, 0].astype(np.int64)
        b = offsets[j] + m[:, 1].astype(np.int64)
        for _ in range(64):  # vectorised union until no root changes
            ra, rb = _find(parent, a), _find(parent, b)
            diff = ra != rb
            if not diff.any():
                break
            lo, hi = np.minimum(ra[diff], rb[diff]), np.maximum(ra[diff], rb[diff])
            parent[hi] = lo
    roots = _find(parent, np.arange(total, dtype=np.int64))
    frames = np.repeat(np.arange(len(n_keypoints)), n_keypoints)
    _, inv, counts = np.unique(roots, return_inverse=True, return_counts=True)
    track_id = np.where(counts[inv] >= 2, inv, -1)
    in_track = track_id >= 0
    if not in_track.any():
        return frames, track_id, TrackStats(0, 0.0, 0, 0)
    tid, fr = track_id[in_track], frames[in_track]
    pairs = np.unique(np.stack([tid, fr], 1), axis=0)
    per_track_frames = np.bincount(pairs[:, 0], minlength=len(counts))
    per_track_obs = np.bincount(tid, minlength=len(counts))
    valid = per_track_obs >= 2
    consistent = valid & (per_track_frames == per_track_obs)
    return (
        frames,
        track_id,
        TrackStats(
            n_tracks=int(consistent.sum()),
            mean_length=float(per_track_obs[consistent].mean()) if consistent.any() else 0.0,
            n_inconsistent=int((valid & ~consistent).sum()),
            n_observations=int(per_track_obs[consistent].sum()),
        ),
    )
