"""Texture: how much of the image has corners a matcher can use.

``textured_fraction``: the share of ``cell``-pixel grid cells whose strongest Shi-Tomasi response
(minimum eigenvalue of the 5x5 structure tensor, image in [0, 1]) is at least ``min_eig``; median
over frames. Blank walls, sky and dark shadows score low.

``repetitive_fraction``: the share of textured ``cell``-pixel cells whose strongest corner has a
near-copy nearby in the same frame: a ``patch``-pixel square around it correlates (normalised
cross-correlation) at least ``min_ncc`` with another position within ``search`` pixels; median over a
few frames. Tiles, grids and other periodic patterns score high: a matcher cannot tell those copies apart.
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


def repetitive_fraction(
    gray: Sequence[np.ndarray],
    *,
    cell: int = 32,
    patch: int = 11,
    search: int = 40,
    min_ncc: float = 0.9,
    min_eig: float = 1e-3,
    frames: int = 4,
) -> float:
    """Median over ``frames`` evenly spread (h, w) uint8 frames of the share (0..1) of textured cells
    whose corner patch repeats within ``search`` px; 0 when no cell is textured."""
    if not gray:
        return 0.0
    r = patch // 2
    out = []
    for i in np.linspace(0, len(gray) - 1, min(frames, len(gray))).round().astype(int):
        f = gray[i].astype(np.float32)
        eig = cv2.cornerMinEigenVal(f / 255.0, 5, 3)
        h, w = f.shape
        textured = repeated = 0
        for y0 in range(0, h - cell + 1, cell):
            for x0 in range(0, w - cell + 1, cell):
                c = eig[y0 : y0 + cell, x0 : x0 + cell]
                dy, dx = np.unravel_index(int(np.argmax(c)), c.shape)
                y, x = y0 + int(dy), x0 + int(dx)
                if c[dy, dx] < min_eig or not (r <= y < h - r and r <= x < w - r):
                    continue
                textured += 1
                ya, xa = max(0, y - search), max(0, x - search)
                area = f[ya : min(h, y + search + 1), xa : min(w, x + search + 1)]
                ncc = cv2.matchTemplate(area, f[y - r : y + r + 1, x - r : x + r + 1], cv2.TM_CCOEFF_NORMED)
                cy, cx = y - r - ya, x - r - xa  # the patch itself, and its shifts by less than its radius
                ncc[max(0, cy - r) : cy + r + 1, max(0, cx - r) : cx + r + 1] = -1.0
                repeated += int(ncc.max() >= min_ncc)
        out.append(repeated / textured if textured else 0.0)
    return float(np.median(out))
