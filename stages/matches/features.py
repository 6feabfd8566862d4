"""Per-frame keypoints and per-pair matches shared by every matching backend.

Keypoints are in pixels of ingest's frames, COLMAP's convention (pixel centres at +0.5: the top-left pixel's
centre is (0.5, 0.5)), so they import into a COLMAP database unchanged.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

#: (i, j) frame indices with i < j.
Pair = tuple[int, int]


@dataclass
class BackendOutput:
    """What one backend produces for one clip.

    ``keypoints[f]``: (K_f, 2) float32 pixel coordinates (COLMAP convention) of frame ``f``.
    ``matches[(i, j)]``: (M, 2) int32 indices into ``keypoints[i]`` and ``keypoints[j]``.
    """

    name: str
    keypoints: list[np.ndarray]
    matches: dict[Pair, np.ndarray] = field(default_factory=dict)
    seconds: float = 0.0


def merge_backends(
    outputs: Sequence[BackendOutput], n_frames: int
) -> tuple[list[np.ndarray], dict[Pair, np.ndarray], list[dict[Pair, np.ndarray]]]:
    """Concatenate the keypoints of every backend per frame and re-index their matches into the merged arrays.

    Returns per-frame (K, 2) float32 keypoints, per-pair (M, 2) int32 matches of all backends (duplicates
    removed), and the same re-indexed matches per backend (in ``outputs`` order).
    """
    offsets = np.zeros((len(outputs), n_frames), dtype=np.int64)
    keypoints: list[np.ndarray] = []
    for f in range(n_frames):
        parts, total = [], 0
        for b, out in enumerate(outputs):
            offsets[b, f] = total
            kp = np.asarray(out.keypoints[f], dtype=np.float32).reshape(-1, 2)
            parts.append(kp)
            total += len(kp)
        keypoints.append(np.concatenate(parts) if parts else np.zeros((0, 2), np.float32))
    matches: dict[Pair, list[np.ndarray]] = {}
    per_backend: list[dict[Pair, np.ndarray]] = []
    for b, out in enumerate(outputs):
        mine = {}
        for (i, j), m in out.matches.items():
            if len(m):
                shifted = np.asarray(m, dtype=np.int64) + np.array([offsets[b, i], offsets[b, j]])
                matches.setdefault((i, j), []).append(shifted)
                mine[(i, j)] = shifted.astype(np.int32)
        per_backend.append(mine)
    merged = {p: np.unique(np.concatenate(ms), axis=0).astype(np.int32) for p, ms in matches.items()}
    return keypoints, merged, per_backend


def mask_keep(points: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """(K,) bool: True where a (K, 2) COLMAP-convention point is outside the movable-object ``mask`` (H, W) bool."""
    if mask is None or len(points) == 0:
        return np.ones(len(points), dtype=bool)
    h, w = mask.shape
    u = np.clip(np.floor(points[:, 0]).astype(np.int64), 0, w - 1)
    v = np.clip(np.floor(points[:, 1]).astype(np.int64), 0, h - 1)
    return ~mask[v, u]


def filter_matches_by_mask(
    keypoints: Sequence[np.ndarray], matches: dict[Pair, np.ndarray], masks: Sequence[np.ndarray | None] | None
) -> dict[Pair, np.ndarray]:
    """Drop matches whose either end lies inside a movable-object mask."""
    if masks is None:
        return matches
    keep = [mask_keep(kp, m) for kp, m in zip(keypoints, masks, strict=True)]
    out = {}
    for (i, j), m in matches.items():
        ok = keep[i][m[:, 0]] & keep[j][m[:, 1]]
        out[(i, j)] = m[ok]
    return out
