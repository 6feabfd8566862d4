"""Static overlays (logos, captions, watermarks burned into the picture).

While the camera moves, scene edges move across the image; an overlay's edges stay on the same pixels.
Canny edges are computed per frame; a pixel is *persistent* when it is on an edge (within 1 pixel) in
at least ``persist`` of the frames and its grey value varies by at most ``max_std`` (std, 0-255) over
them. Persistent pixels are grouped (closing with a kernel of
``group_frac`` of the image width) into connected components; ``overlay_fraction`` is the summed area
of their bounding boxes over the image area. Meaningless for a camera that does not move (then every
edge persists): the caller only uses it when the parallax ``motion`` score says the camera moves.

A straight scene edge along the direction of motion (a wall's top edge or a row of tiles seen on a
sideways walk) also keeps its pixels and grey values: the aperture problem. A logo or caption has edges
in every direction, so a component counts only when the grey gradients of its persistent pixels are
spread over directions: the smaller over the larger eigenvalue of their structure tensor (0 for one
straight edge, 1 for all directions alike) is at least ``min_isotropy``.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np


def overlay_fraction(
    gray: Sequence[np.ndarray],
    *,
    persist: float = 0.9,
    max_std: float = 8.0,
    group_frac: float = 0.03,
    min_pixels: int = 20,
    min_isotropy: float = 0.2,
) -> tuple[float, tuple[int, int, int, int] | None]:
    """(fraction of the image covered by static-edge boxes, largest box (x, y, w, h) or None)."""
    if len(gray) < 3:
        return 0.0, None
    k3 = np.ones((3, 3), np.uint8)
    acc = np.zeros(gray[0].shape, np.float32)
    s1 = np.zeros(gray[0].shape, np.float64)
    s2 = np.zeros(gray[0].shape, np.float64)
    for g in gray:
        e = cv2.Canny(cv2.GaussianBlur(g, (3, 3), 0), 50, 150)
        acc += cv2.dilate(e, k3) > 0
        s1 += g
        s2 += g.astype(np.float64) ** 2
    mean = s1 / len(gray)
    std = np.sqrt(np.maximum(s2 / len(gray) - mean**2, 0.0))
    # an overlay edge keeps its grey values; a scene edge that merely stays near (tracked subject,
    # focus of expansion, a periodic pattern) changes them, since edges are where grey values are steep
    stuck = (((acc / len(gray)) >= persist) & (std <= max_std)).astype(np.uint8)
    h, w = stuck.shape
    k = max(3, round(group_frac * w)) | 1
    grouped = cv2.morphologyEx(stuck, cv2.MORPH_CLOSE, np.ones((k, k), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(grouped, connectivity=8)
    gx = cv2.Sobel(mean, cv2.CV_64F, 1, 0, ksize=3)
    gy = cv2.Sobel(mean, cv2.CV_64F, 0, 1, ksize=3)
    area, largest, best = 0, None, 0
    for i in range(1, n):
        x, y, bw, bh, npx = stats[i]
        if npx < min_pixels or edge_isotropy(gx, gy, (labels == i) & (stuck > 0)) < min_isotropy:
            continue
        area += bw * bh
        if bw * bh > best:
            best, largest = bw * bh, (int(x), int(y), int(bw), int(bh))
    return float(area) / (h * w), largest


def edge_isotropy(gx: np.ndarray, gy: np.ndarray, where: np.ndarray) -> float:
    """Smaller over larger eigenvalue of the structure tensor of the gradients (``gx``, ``gy``, (H, W)) at
    the pixels ``where`` (bool (H, W)): 0 when they all point one way, 1 when spread evenly; 0 when flat."""
    x, y = gx[where], gy[where]
    xy = float(np.sum(x * y))
    lo, hi = np.linalg.eigvalsh(np.array([[float(np.sum(x * x)), xy], [xy, float(np.sum(y * y))]]))
    return float(lo / hi) if hi > 1e-12 else 0.0
