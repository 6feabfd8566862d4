"""SIFT backend (OpenCV): RootSIFT descriptors, Lowe ratio test and a mutual nearest-neighbour check."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from stages.matches.features import Pair, mask_keep


@dataclass
class SiftFeatures:
    """``keypoints``: (K, 2) float32 pixels (COLMAP convention, +0.5); ``descriptors``: (K, 128) float32 RootSIFT,
    unit norm; ``scales``: (K,) keypoint size in pixels; ``oris``: (K,) orientation in degrees."""

    keypoints: np.ndarray
    descriptors: np.ndarray
    scales: np.ndarray
    oris: np.ndarray


def detect(
    gray: np.ndarray,
    max_keypoints: int,
    mask: np.ndarray | None = None,
    contrast: float = 0.02,
    upscale_below: int = 0,
) -> SiftFeatures:
    """SIFT on an (H, W) uint8 image; keypoints inside the movable-object ``mask`` (H, W) bool are dropped.

    ``contrast``: OpenCV's contrastThreshold. Images whose longer side is below ``upscale_below`` pixels are
    upsampled by 2 first (small frames give ~5x the verified matches that way); keypoints stay in input pixels."""
    sift = cv2.SIFT_create(nfeatures=max_keypoints, contrastThreshold=contrast)
    up = 2.0 if max(gray.shape) < upscale_below else 1.0
    img = cv2.resize(gray, None, fx=up, fy=up, interpolation=cv2.INTER_CUBIC) if up > 1 else gray
    kps, desc = sift.detectAndCompute(img, None)
    if desc is None or not kps:
        z = np.zeros((0,), np.float32)
        return SiftFeatures(np.zeros((0, 2), np.float32), np.zeros((0, 128), np.float32), z, z)
    # OpenCV's SIFT doubles the image (bilinear, pixel centres at integers) and halves the coordinates it
    # finds there, which puts them 0.25 px right of and below where they are in its input; COLMAP's pixel
    # centres are at +0.5 and our 2x upsampling maps back as (x + 0.25) / up. Measured against pycolmap's SIFT
    # on the same frames, these coordinates agree to 0.01 px (they were 0.25 px off with + 0.5).
    pts = (np.array([k.pt for k in kps], dtype=np.float32) + 0.25) / up
    desc = desc.astype(np.float32)
    desc /= np.maximum(desc.sum(axis=1, keepdims=True), 1e-12)  # RootSIFT: L1-normalise then sqrt
    desc = np.sqrt(desc)
    feats = SiftFeatures(
        pts, desc, np.array([k.size for k in kps], np.float32) / up, np.array([k.angle for k in kps], np.float32)
    )
    keep = mask_keep(pts, mask)
    return SiftFeatures(feats.keypoints[keep], feats.descriptors[keep], feats.scales[keep], feats.oris[keep])


def _distance(sim: np.ndarray) -> np.ndarray:
    """Euclidean distance of unit vectors from their cosine similarity."""
    return np.sqrt(np.maximum(2.0 - 2.0 * sim, 0.0))


def match_descriptors(d1: np.ndarray, d2: np.ndarray, ratio: float, mutual: bool = True) -> np.ndarray:
    """Nearest neighbours of unit descriptors (K1, D) and (K2, D) with Lowe's ratio test on distances (the
    nearest below ``ratio`` times the second nearest). Returns (M, 2) int32 index pairs.

    ``mutual``: the match must also be the nearest neighbour in the other direction and pass the ratio test
    there (COLMAP's cross-check): a mutual-nearest check without the reverse ratio test lets through more
    wrong matches (docs/benchmarks.md). Only row reductions and column maxima are used, because a column
    argmax is much slower in numpy."""
    if len(d1) < 2 or len(d2) < 2:
        return np.zeros((0, 2), np.int32)
    sim = np.ascontiguousarray(d1, np.float32) @ np.ascontiguousarray(d2, np.float32).T
    rows = np.arange(len(d1))
    best = np.argmax(sim, axis=1)
    s1 = sim[rows, best]
    top = s1 >= sim.max(axis=0)[best]  # row i is its nearest column's nearest row
    sim[rows, best] = -np.inf  # every row's nearest
    ok = _distance(s1) < ratio * _distance(sim.max(axis=1))
    if mutual:
        # The second nearest row of a mutual match's column: the column maximum of what is left, or the
        # nearest of another row that also points at this column (masked above).
        second = sim.max(axis=0)
        np.maximum.at(second, best[~top], s1[~top])
        ok &= top & (_distance(s1) < ratio * _distance(second[best]))
    idx = np.nonzero(ok)[0]
    return np.stack([idx, best[idx]], axis=1).astype(np.int32)


def match_pairs(features: Sequence[SiftFeatures], pairs: Sequence[Pair], ratio: float) -> dict[Pair, np.ndarray]:
    """Ratio-test + mutual matches for every pair."""
    return {(i, j): match_descriptors(features[i].descriptors, features[j].descriptors, ratio) for i, j in pairs}
