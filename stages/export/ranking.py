"""Covisibility of exported frames and the ``ranking.npy`` derived from it.

``ranking.npy`` is an (N, N) int32 array: row ``i`` lists every frame index of the scene, ordered by
decreasing covisibility with frame ``i`` (the number of sparse 3D points both frames observe), ties
broken by temporal distance ``|i - j|`` then by index. Row ``i`` starts with ``i`` itself. A trainer
that samples "frames that see the same things" takes a prefix of a row.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence

import numpy as np


def covisibility(tracks: Iterable[Sequence[int]], n_frames: int) -> np.ndarray:
    """(N, N) int64 counts of 3D points seen by both frames; the diagonal counts points per frame.

    ``tracks``: per 3D point the indices (0..N-1) of the frames observing it (repeats are ignored).
    """
    covis = np.zeros((n_frames, n_frames), dtype=np.int64)
    for track in tracks:
        idx = np.unique(np.asarray(track, dtype=np.int64))
        if idx.size == 0:
            continue
        if idx.min() < 0 or idx.max() >= n_frames:
            raise ValueError(f"track frame index out of range 0..{n_frames - 1}: {idx.tolist()}")
        covis[np.ix_(idx, idx)] += 1
    return covis


def covisibility_ranking(covis: np.ndarray) -> np.ndarray:
    """(N, N) int32 ranking from an (N, N) covisibility matrix, as described in the module docstring."""
    covis = np.asarray(covis)
    n = covis.shape[0]
    if covis.shape != (n, n):
        raise ValueError(f"covisibility must be square, got shape {covis.shape}")
    idx = np.arange(n)
    out = np.empty((n, n), dtype=np.int32)
    for i in range(n):
        score = covis[i].astype(np.float64).copy()
        score[i] = np.inf  # a frame comes first in its own row, whatever its count
        # np.lexsort sorts by the last key first: score (descending), then |i - j|, then j.
        out[i] = np.lexsort((idx, np.abs(idx - i), -score))
    return out
