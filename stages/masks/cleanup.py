"""Mask cleanup: morphology, small-component removal, temporal consistency, dilation."""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np


def clean(mask: np.ndarray, *, open_px: int, min_area_frac: float, close_px: int) -> np.ndarray:
    """(h, w) bool: opened (drops specks), closed (fills holes), components smaller than
    ``min_area_frac`` of the image dropped."""
    m = mask.astype(np.uint8)
    if open_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_OPEN, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * open_px + 1,) * 2))
    if close_px > 0:
        m = cv2.morphologyEx(m, cv2.MORPH_CLOSE, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * close_px + 1,) * 2))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_area_frac * m.size
    return keep[lab]


def temporal(masks: Sequence[np.ndarray], *, support_px: int) -> list[np.ndarray]:
    """Keep a pixel of frame i when a neighbour frame's mask, dilated by ``support_px``, also covers it
    (an object moving between frames stays within that reach; isolated one-frame blobs do not)."""
    n = len(masks)
    if n < 3 or support_px <= 0:
        return [m.copy() for m in masks]
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * support_px + 1,) * 2)
    grown = [cv2.dilate(m.astype(np.uint8), k) > 0 for m in masks]
    out = []
    for i, m in enumerate(masks):
        near = np.zeros_like(m)
        if i > 0:
            near |= grown[i - 1]
        if i < n - 1:
            near |= grown[i + 1]
        out.append(m & near)
    return out


def dilate(mask: np.ndarray, px: int) -> np.ndarray:
    if px <= 0:
        return mask.copy()
    return cv2.dilate(mask.astype(np.uint8), cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * px + 1,) * 2)) > 0
