"""Does the scene continue across a candidate cut? Verified two-view geometry on both sides.

A candidate cut at dense-pass frame ``c`` (pair c-1 -> c) is tested on frames a few steps before it
(``c - o``) and after it (``c - 1 + o``) for each offset ``o``: SIFT matches (Lowe's ratio test) that a
fundamental matrix (USAC MAGSAC, 1.5 px at the work size) explains. Pairs are tried in order of their
time gap; the first pair with ``min_inliers`` inliers links the two sides (the scene continues; a
passing occluder, a blur burst or an exposure jump on the nearest frames does not break the link
when frames further out still see the scene).

Without a geometric link the colours decide: a cut changes the hue-saturation histogram across it far
more than between neighbouring frames on one side; a large viewpoint jump over the same scene (a hand-
held camera circling an object) keeps it. Units: the histogram distance is Bhattacharyya (0 = same,
1 = disjoint).
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from stages.common.usac import find_fundamental
from stages.prefilter.heuristic.cuts import match_features, sift_features

Features = tuple[np.ndarray, np.ndarray | None]


@dataclass(frozen=True)
class Link:
    """The verified matches between two frames: ``inliers`` of the fundamental matrix, and the share
    of a 4 x 4 grid's cells that hold an inlier in the first and in the second frame."""

    inliers: int
    cells_a: float
    cells_b: float


@dataclass(frozen=True)
class CutCheck:
    """The outcome of one candidate cut (dense-pass indices). ``pair``: the first linked pair (before,
    after), None when no pair links; ``near``: the link of the nearest pair (c-1, c); ``colour_jump``:
    histogram distance across the cut / the largest one between neighbours on either side."""

    at: int
    cut: bool
    pair: tuple[int, int] | None
    link: Link | None
    near: Link | None
    colour_cross: float
    colour_jump: float


def side_frames(c: int, lo: int, hi: int, offsets: Sequence[int]) -> tuple[list[int], list[int]]:
    """Frames before (``c - o`` >= lo) and after (``c - 1 + o`` < hi) a cut at ``c``, nearest first."""
    before = sorted({c - o for o in offsets if c - o >= lo}, reverse=True)
    after = sorted({c - 1 + o for o in offsets if c - 1 + o < hi})
    return before, after


def colour_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Bhattacharyya distance of two :func:`~stages.prefilter.heuristic.cuts.hs_histogram` results (0 = identical, 1 = disjoint)."""
    return float(cv2.compareHist(a, b, cv2.HISTCMP_BHATTACHARYYA))


def cell_share(points: np.ndarray, size: tuple[int, int], cells: int = 4) -> float:
    """Share of a ``cells`` x ``cells`` grid over an image of ``size`` = (w, h) holding one of ``points``."""
    if len(points) == 0:
        return 0.0
    w, h = size
    cx = np.clip((points[:, 0] * cells / w).astype(int), 0, cells - 1)
    cy = np.clip((points[:, 1] * cells / h).astype(int), 0, cells - 1)
    return len(np.unique(cy * cells + cx)) / cells**2


class SceneMatcher:
    """SIFT features of grey frames, computed once per frame and shared by every test on a clip.

    ``frame(i)``: the (h, w) uint8 grey frame i at the work size; ``hists[i]``: its :func:`hs_histogram`."""

    def __init__(self, frame: Callable[[int], np.ndarray], hists: Sequence[np.ndarray]) -> None:
        self._frame, self._hists = frame, hists
        self._feats: dict[int, Features] = {}

    def features(self, i: int) -> Features:
        if i not in self._feats:
            self._feats[i] = sift_features(self._frame(i))
        return self._feats[i]

    def histogram(self, i: int) -> np.ndarray:
        return self._hists[i]

    def link(self, a: int, b: int) -> Link:
        """Verified matches of frames a and b (fundamental matrix, 1.5 px)."""
        pa, pb = match_features(self.features(a), self.features(b))
        if len(pa) < 8:
            return Link(0, 0.0, 0.0)
        F, inl = find_fundamental(pa, pb, 1.5)
        if F is None or inl is None:
            return Link(0, 0.0, 0.0)
        keep = inl.ravel() == 1
        h, w = self._frame(a).shape[:2]
        return Link(int(keep.sum()), cell_share(pa[keep], (w, h)), cell_share(pb[keep], (w, h)))

    def colour_change(self, before: Sequence[int], after: Sequence[int]) -> tuple[float, float]:
        """(median histogram distance across, that / the largest distance between neighbouring frames
        on one side; the latter floored at 0.02 so that a still shot does not make any change a jump)."""
        cross = float(np.median([colour_distance(self.histogram(a), self.histogram(b)) for a in before for b in after]))
        within = [
            colour_distance(self.histogram(x), self.histogram(y))
            for side in (before, after)
            for x, y in itertools.pairwise(side)
        ]
        # 0.02: the Bhattacharyya distance between two frames of a still, evenly lit shot
        return cross, cross / max(max(within, default=0.0), 0.02)


def check_cut(
    m: SceneMatcher,
    c: int,
    before: Sequence[int],
    after: Sequence[int],
    *,
    min_inliers: int,
    colour_min: float,
    colour_ratio: float,
) -> CutCheck:
    """Test the candidate cut at ``c`` on the frames ``before`` and ``after`` it (nearest first): a cut
    when no pair links (``min_inliers``) and the colours jump (distance across >= ``colour_min`` and
    >= ``colour_ratio`` x the largest neighbour distance)."""
    pairs = sorted(((a, b) for a in before for b in after), key=lambda p: (p[1] - p[0], p[1]))
    near = m.link(c - 1, c) if before and after and before[0] == c - 1 and after[0] == c else None
    found = None
    for a, b in pairs:
        link = near if (a, b) == (c - 1, c) and near is not None else m.link(a, b)
        if link.inliers >= min_inliers:
            found = ((a, b), link)
            break
    cross, jump = m.colour_change(before, after)
    if found is not None:
        return CutCheck(c, False, found[0], found[1], near, cross, jump)
    cut = cross >= colour_min and jump >= colour_ratio
    return CutCheck(c, cut, None, None, near, cross, jump)
