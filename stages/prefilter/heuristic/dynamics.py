"""Scene dynamics and dynamic dominance from motion that the camera does not explain.

Uses the ``motion`` mask backend's core (:func:`stages.masks.motion.raw_masks`: pixels whose flow
disagrees with the pair's camera geometry in both neighbour pairs, cleaned). ``moving_fraction`` per
frame; the clip is Dynamic when the configured quantile of the per-frame fractions reaches the
configured share; ``dominance`` is the median fraction (dynamic dominance when > 0.9).

Known blind spot: motion along epipolar lines (e.g. people walking parallel to a sideways-translating
camera) satisfies the fundamental matrix and is not seen.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from stages.masks.cleanup import clean
from stages.masks.motion import raw_masks
from stages.prefilter.frames import evenly


def moving_fractions(
    gray: Sequence[np.ndarray],
    *,
    residual_px: float,
    residual_rel: float = 0.05,
    max_frames: int = 12,
    target_px: float = 12.0,
    max_gap: int = 4,
) -> np.ndarray:
    """(K,) fraction of pixels moving independently of the camera, for up to ``max_frames`` evenly
    spread frames of (h, w) uint8, each compared with the frames ``gap`` before and after it (``gap``:
    background moves about ``target_px`` pixels, at most ``max_gap`` frames; a wide gap lets motion
    that is nearly along the epipolar lines build up beyond the flow noise)."""
    masks = raw_masks(
        gray,
        residual_px=residual_px,
        residual_rel=residual_rel,
        target_px=target_px,
        max_gap=max_gap,
        frames=evenly(len(gray), max_frames),
    )
    return np.asarray([clean(m, open_px=1, min_area_frac=0.001, close_px=2).mean() for m in masks])
