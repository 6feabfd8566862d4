"""Gradual transitions (dissolves, fades): two shots blended over a window of frames.

A candidate window [a, b] (``b = a + length`` dense-pass frames) is one where the hue-saturation
histogram moves far from a to b (Bhattacharyya distance >= ``colour_min``), no single consecutive step
carries most of that move (that is a cut, found by the cut test), and no overlapping window moves more.
It is a dissolve when frames at and beyond its ends share no verified two-view geometry (the test of
:mod:`.continuity`, colours included) while its middle frame shares one with each end: a superposition
of both scenes. A camera that pans fast is continuous from a to b through frames that see either
the one scene or the other, never both at once.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from stages.prefilter.heuristic.continuity import SceneMatcher, check_cut, colour_distance


@dataclass(frozen=True)
class DissolveCheck:
    """One candidate window (dense-pass indices ``a`` < ``b``); ``mid_inliers``: verified matches of its
    middle frame with ``a`` and with ``b``."""

    a: int
    b: int
    dissolve: bool
    colour_cross: float
    mid_inliers: tuple[int, int]


def candidate_windows(
    hists: Sequence, *, length: int, colour_min: float, max_step_share: float
) -> list[tuple[int, int]]:
    """Windows (a, a + length) over the (18, 8) histograms ``hists`` that pass the colour tests above."""
    n = len(hists)
    if n <= length:
        return []
    steps = [colour_distance(hists[i], hists[i + 1]) for i in range(n - 1)]
    moves = [colour_distance(hists[a], hists[a + length]) for a in range(n - length)]
    out = []
    for a, d in enumerate(moves):
        lo, hi = max(0, a - length + 1), min(len(moves), a + length)
        if d < colour_min or d < max(moves[lo:hi]) or max(steps[a : a + length]) > max_step_share * d:
            continue
        if out and a - out[-1][0] < length:
            continue  # a plateau of equal moves: the first window stands for it
        out.append((a, a + length))
    return out


def window_frames(a: int, b: int, n: int, offsets: Sequence[int]) -> tuple[list[int], list[int], int]:
    """(frames at and before ``a``, at and after ``b``, nearest first; the middle frame)."""
    before = sorted({a + 1 - o for o in offsets if a + 1 - o >= 0}, reverse=True)
    after = sorted({b - 1 + o for o in offsets if b - 1 + o < n})
    return before, after, (a + b) // 2


def check_dissolve(
    m: SceneMatcher,
    a: int,
    b: int,
    before: Sequence[int],
    after: Sequence[int],
    *,
    min_inliers: int,
    colour_min: float,
    colour_ratio: float,
) -> DissolveCheck:
    """Test the window [a, b]: its sides unlinked with a colour jump, its middle frame linked to both
    ends by at least half of ``min_inliers`` (a blend halves the contrast of each scene's features)."""
    mid = (a + b) // 2
    sides = check_cut(m, b, before, after, min_inliers=min_inliers, colour_min=colour_min, colour_ratio=colour_ratio)
    ins = (m.link(a, mid).inliers, m.link(mid, b).inliers)
    both = min(ins) >= min_inliers / 2
    return DissolveCheck(a, b, sides.cut and both, sides.colour_cross, ins)
