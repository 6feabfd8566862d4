"""Motion blur: edges smeared along the direction the image moves.

For a frame whose content moves (dense flow to its neighbour, median |f| >= ``min_motion_px``), the
directional gradient ratio r = p99|dI/du| / p99|dI/dv| (99th percentiles: the steepest edges), u the dominant flow direction and v
perpendicular to it. Motion blur of length L low-passes along u only, so r falls well below 1 as L
grows; sharp frames of the same scene give r ~ 1 (scene edges have no preferred relation to the
motion). ``blur_ratio``: median r over moving frames (1.0 when no frame moves).
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from stages.prefilter.heuristic.flow import dis_flow


def directional_ratio(gray: np.ndarray, direction: np.ndarray) -> float:
    """p99|dI/du| / p99|dI/dv| (the steepest edges) for unit ``direction`` u (2,) (x, y) on a (h, w) uint8 frame."""
    g = gray.astype(np.float32)
    gx = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3)
    gy = cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    u = np.percentile(np.abs(gx * direction[0] + gy * direction[1]), 99)
    v = np.percentile(np.abs(-gx * direction[1] + gy * direction[0]), 99)
    return float(u / max(v, 1e-6))


def blur_ratio(gray: Sequence[np.ndarray], *, min_motion_px: float = 2.0) -> tuple[float, int]:
    """(median directional ratio over moving frames, number of moving frames)."""
    ratios = []
    for i in range(len(gray) - 1):
        f = dis_flow(gray[i], gray[i + 1], cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST).reshape(-1, 2)
        med = np.median(f, axis=0)
        norm = float(np.hypot(*med))
        if norm < min_motion_px:
            continue
        ratios.append(directional_ratio(gray[i], med / norm))
    return (float(np.median(ratios)) if ratios else 1.0), len(ratios)
