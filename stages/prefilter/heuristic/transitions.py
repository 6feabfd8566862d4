"""Shot transitions of a clip: confirmed cuts, dissolves and obstructions, from one dense pass.

Candidates come from the flow residual of consecutive frames (:mod:`.cuts`) and from the colour
windows of :mod:`.dissolve`; the frames their tests need are decoded once at the work size and each
candidate is tested with :mod:`.continuity`. A candidate cut whose nearest frames (c-1, c) share no
verified scene while frames further out on both sides do is an obstruction: something near the lens (or
a blur burst, which this test does not tell apart) hid the scene in the frames between the linking pair.
Indices: dense-pass positions inside, source frame indices (videos) or ingest positions in the result.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stages.ingest.media import read_frames
from stages.prefilter.frames import to_gray
from stages.prefilter.heuristic import cuts
from stages.prefilter.heuristic.continuity import CutCheck, SceneMatcher, check_cut, side_frames
from stages.prefilter.heuristic.dissolve import candidate_windows, check_dissolve, window_frames


@dataclass(frozen=True)
class Transitions:
    """What the cut, dissolve and obstruction tests found; frame numbers as in the module docstring.
    ``dissolves``: (first, last) frame of each window; ``obstructions``: (first, last) hidden frames."""

    cut_frames: list[int]
    dissolves: list[tuple[int, int]]
    obstructions: list[tuple[int, int]]
    scores: dict[str, Any] = field(default_factory=dict)


def is_obstruction(check: CutCheck) -> bool:
    """A refuted candidate cut whose linking pair is not its nearest pair: the frames between did not
    see the scene that the frames around them share."""
    return not check.cut and check.pair is not None and check.pair != (check.at - 1, check.at)


def find_transitions(cfg: Any, source: str, source_kind: str, frames: Sequence[np.ndarray]) -> Transitions:
    """Cuts, dissolves and obstructions of one clip. ``frames``: ingest RGB frames (one size);
    ``cfg``: the prefilter Config."""
    video = source_kind == "video" and cfg.cut_dense
    if video:
        idx, dense, hists = cuts.dense_grey(Path(source), max_side=cfg.cut_side, max_frames=cfg.cut_max_frames)
    else:
        idx = list(range(len(frames)))
        dense = [to_gray(f, cfg.cut_side) for f in frames]
        hists = [cuts.hs_histogram(f) for f in frames]
    n = len(dense)
    scores = cuts.pair_scores(dense)
    cand = cuts.find_cuts(scores, min_score=cfg.cut_min_score, ratio=cfg.cut_ratio, window=cfg.cut_window)
    windows = (
        candidate_windows(
            hists, length=cfg.dissolve_frames, colour_min=cfg.cut_colour_min, max_step_share=cfg.dissolve_max_step
        )
        if video
        else []
    )
    bounds = [0, *cand, n]  # a candidate's sides stop at its neighbouring candidates
    sides = {c: side_frames(c, bounds[i], bounds[i + 2], cfg.cut_offsets) for i, c in enumerate(cand)}
    wsides = {w: window_frames(*w, n, cfg.cut_offsets) for w in windows}
    need = sorted(
        {j for b, a in sides.values() for j in (*b, *a)} | {j for b, a, m in wsides.values() for j in (*b, *a, m)}
    )
    work = _work_frames(source, idx, need, cfg.work_side) if video else None
    m = SceneMatcher(lambda j: work[j] if work is not None else to_gray(frames[j], cfg.work_side), hists)
    kw = {"min_inliers": cfg.cut_min_inliers, "colour_min": cfg.cut_colour_min, "colour_ratio": cfg.cut_colour_ratio}
    checks = [check_cut(m, c, *sides[c], **kw) for c in cand]
    dissolves = [d for w in windows if (d := check_dissolve(m, *w, *wsides[w][:2], **kw)).dissolve]
    cut_at = [c.at for c in checks if c.cut and not any(d.a < c.at <= d.b for d in dissolves)]
    obstructions = [(int(idx[c.pair[0] + 1]), int(idx[c.pair[1] - 1])) for c in checks if is_obstruction(c) and c.pair]
    return Transitions(
        cut_frames=[int(idx[c]) for c in cut_at],
        dissolves=[(int(idx[d.a]), int(idx[d.b])) for d in dissolves],
        obstructions=obstructions,
        scores={
            "n_cuts": len(cut_at),
            "cut_score_max": float(scores.max()) if len(scores) else 0.0,
            "cut_score_margin": cuts.score_margin(scores, cut_at, cfg.cut_min_score),
            "cut_candidates": len(cand),
            "cut_colour_jump_min": min((c.colour_jump for c in checks if c.cut), default=None),
            "n_obstructions": len(obstructions),
            "n_dissolves": len(dissolves),
        },
    )


def _work_frames(source: str, idx: Sequence[int], need: Sequence[int], side: int) -> dict[int, np.ndarray]:
    """Grey frames at the work size for the dense positions ``need``, decoded in one pass of the video."""
    if not need:
        return {}
    decoded = read_frames(Path(source), [idx[j] for j in need], max_side=side)
    return {j: cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for j, (_, f) in zip(need, decoded, strict=False)}
