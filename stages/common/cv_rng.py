"""Per-pair seeding of OpenCV's random generator.

OpenCV's RNG, which its USAC estimators (``findFundamentalMat``, ``findEssentialMat``) draw from, is per
thread. Seeding it from the image pair right before each estimate makes the estimate independent of the
thread that runs it and of the pairs estimated before it: the same pair gives the same result serially,
on a thread pool, or in another process.
"""

from __future__ import annotations

import cv2


def pair_seed(i: int, j: int) -> int:
    """A deterministic 31-bit seed for the pair of frame indices (i, j)."""
    return (i * 1_000_003 + j) % (2**31 - 1)


def seed_for_pair(i: int, j: int) -> None:
    """Seed the calling thread's OpenCV RNG for the pair (i, j)."""
    cv2.setRNGSeed(pair_seed(i, j))
