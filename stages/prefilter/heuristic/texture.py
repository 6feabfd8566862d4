"""Texture: how much of the image has corners a matcher can use.

``textured_fraction``: the share of ``cell``-pixel grid cells whose strongest Shi-Tomasi response
(minimum eigenvalue of the 5x5 structure tensor, image in [0, 1]) is at least ``min_eig``; median
over frames. Blank walls, sky and dark shadows score low.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np


def textured_fraction(gray: Sequence[np.ndarray], *, cell: int = 16, min_eig: float = 1e-3) -> float:
    """Median over (h, w) uint8 frames of the fraction of textured cells (0..1)."""
    out = []
    for g in gray:
        eig = cv2.cornerMinEigenVal(g.astype(np.float32) / 255.0, 5, 3)
        h, w = (g.shape[0] // cell) * cell, (g.shape[1] // cell) * cell
        cells = eig[:h, :w].reshape(h // cell, cell, w // cell, cell).max(axis=(1, 3))
        out.append(float((cells >= min_eig).mean()))
    return float(np.median(out)) if out else 0.0
