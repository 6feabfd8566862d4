"""Non-physical content: screen recordings, UI and slides.

A camera image has photon noise and continuous tones; rendered UI and text are large areas of exactly
one colour drawn from a small palette.

- ``flat_fraction``: share of pixels whose 3x3 Sobel gradient is exactly zero (median over frames);
- ``palette``: number of colours (5 bits per channel) needed to cover 99 % of the pixels (median).

A clip is a screen recording / graphics when flat_fraction >= ``min_flat`` and palette <= ``max_palette``
(both: a flat-shaded render of a textureless room is flat but has shading, hence many colours; a grey
camera is few-coloured but not flat). Animation rendered like a film (shaded 3D) is not caught here.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np


def flat_and_palette(rgb: Sequence[np.ndarray], *, cover: float = 0.99) -> tuple[float, int]:
    """(median flat fraction, median palette size) over RGB uint8 (h, w, 3) frames."""
    flats, pals = [], []
    for f in rgb:
        g = cv2.cvtColor(f, cv2.COLOR_RGB2GRAY).astype(np.int16)
        gx = cv2.Sobel(g, cv2.CV_16S, 1, 0)
        gy = cv2.Sobel(g, cv2.CV_16S, 0, 1)
        flats.append(float(((gx == 0) & (gy == 0)).mean()))
        q = (f >> 3).astype(np.int32)
        codes = (q[..., 0] << 10) | (q[..., 1] << 5) | q[..., 2]
        counts = np.sort(np.bincount(codes.ravel(), minlength=1 << 15))[::-1]
        pals.append(int(np.searchsorted(np.cumsum(counts), cover * codes.size) + 1))
    return float(np.median(flats)), int(np.median(pals))
