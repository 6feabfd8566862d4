"""The heuristic backend: measure what the paper's prompt asks about, then apply its rules in order.

Step 1 (REJECT_HARD): shot cuts, non-physical content (screen recording / UI), severe motion blur, heavy
static overlay. Step 2 (REJECT_SOFT): stationary camera, rotation/zoom only (no parallax), lack of
texture, dynamic dominance. Step 3: Static / Dynamic. Every score is returned (manifest columns) and
every threshold comes from :class:`~stages.prefilter.stage.Config`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stages.prefilter.frames import common_size, to_gray
from stages.prefilter.heuristic import blur, cuts, dynamics, overlay, parallax, synthetic_content, texture
from stages.prefilter.prompt import Verdict

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HeuristicResult:
    verdict: Verdict
    scores: dict[str, Any]  # manifest columns
    cut_frames: list[int]  # source frame indices (videos) or ingest frame positions (folders)


def classify(
    cfg: Any, frames: list[np.ndarray], entries: list[dict[str, Any]], source: str, source_kind: str
) -> HeuristicResult:
    """Scores and verdict for one clip. ``frames``: ingest RGB frames; ``cfg``: the prefilter Config."""
    own_size = frames
    frames = common_size(frames)
    gray = [to_gray(f, cfg.work_side) for f in frames]

    # shot cuts: a dense low-res pass of the video (exact source indices), or the ingest frames (folders)
    if source_kind == "video" and cfg.cut_dense:
        idx, dense = cuts.dense_grey(Path(source), max_side=cfg.cut_side, max_frames=cfg.cut_max_frames)
    else:
        idx, dense = list(range(len(frames))), [to_gray(f, cfg.cut_side) for f in frames]
    cut_scores = cuts.pair_scores(dense)
    cut_at = cuts.find_cuts(cut_scores, min_score=cfg.cut_min_score, ratio=cfg.cut_ratio, window=cfg.cut_window)
    if source_kind != "video" or not cfg.cut_dense:
        # sparse frames: flow cannot follow large motion; a cut must also break the rigid scene
        cut_at = [c for c in cut_at if not cuts.shares_scene(gray[c - 1], gray[c], min_inliers=cfg.cut_min_inliers)[0]]
    cut_frames = [int(idx[c]) for c in cut_at]

    flat, palette = synthetic_content.flat_and_palette([_shrink(f, cfg.work_side) for f in frames])
    screen = flat >= cfg.screen_min_flat and palette <= cfg.screen_max_palette

    par = parallax.parallax_scores(gray, span=cfg.parallax_span, anchors=cfg.parallax_anchors)
    collection = len({f.shape for f in own_size}) > 1
    if source_kind != "video" and (collection or par.n_pairs == 0):
        # photos of several sizes (a collection), or a folder KLT cannot follow: nothing to track from frame
        # to frame (KLT through photos resized to one size can "follow" a few points on sky or a wall); match
        # the photos instead, each at its own size
        par = parallax.matched_parallax_scores(
            [to_gray(f, cfg.work_side) for f in own_size], anchors=cfg.parallax_anchors
        )
    moving_camera = par.motion >= cfg.stationary_max_motion
    ratio, n_moving = blur.blur_ratio(gray, min_motion_px=cfg.blur_min_motion_px)
    ov, box = (
        overlay.overlay_fraction(gray, persist=cfg.overlay_persist, max_std=cfg.overlay_max_std)
        if moving_camera
        else (0.0, None)
    )
    tex = texture.textured_fraction(gray, min_eig=cfg.texture_min_eig)
    fr = dynamics.moving_fractions(
        gray,
        residual_px=cfg.dynamic_residual_px,
        max_frames=cfg.dynamic_frames,
        target_px=cfg.dynamic_target_px,
        max_gap=cfg.dynamic_max_gap,
    )
    dyn_q = float(np.quantile(fr, cfg.dynamic_quantile)) if len(fr) else 0.0
    dominance = float(np.median(fr)) if len(fr) else 0.0
    scene = "Dynamic" if dyn_q >= cfg.dynamic_min_fraction else "Static"

    scores: dict[str, Any] = {
        "n_cuts": len(cut_frames),
        "cut_score_max": float(cut_scores.max()) if len(cut_scores) else 0.0,
        "cut_score_margin": cuts.score_margin(cut_scores, cut_at, cfg.cut_min_score),
        "flat_fraction": flat,
        "palette_colours": palette,
        "blur_ratio": ratio,
        "blur_moving_frames": n_moving,
        "overlay_fraction": ov,
        "camera_motion": par.motion,
        "parallax": par.parallax,
        "parallax_pairs": par.n_pairs,
        "textured_fraction": tex,
        "moving_fraction": dyn_q,
        "dynamic_dominance": dominance,
    }
    reasons_hard = []
    if cut_frames and (source_kind == "video" or cfg.cut_reject_folders):
        reasons_hard.append(f"shot cuts at source frames {cut_frames}")
    if screen:
        reasons_hard.append(f"screen recording / graphics ({flat:.0%} flat pixels, {palette} colours)")
    if n_moving >= cfg.blur_min_frames and ratio < cfg.blur_max_ratio:
        reasons_hard.append(f"severe motion blur (gradient ratio {ratio:.2f} along motion)")
    if ov >= cfg.overlay_max_fraction:
        reasons_hard.append(f"static overlay covering {ov:.1%} of the frame at {box}")
    if reasons_hard:
        return HeuristicResult(Verdict("REJECT_HARD", "; ".join(reasons_hard), scene), scores, cut_frames)
    reasons_soft = []
    if par.n_pairs == 0:
        # nothing was measured: no frame pair shares enough verified matches (SIFT fails the two Sacre-Coeur
        # photos of LightGlue's demo, and so does the matches stage): not evidence of a still camera
        reasons_soft.append("camera motion unmeasurable: no two frames share 15 matches a fundamental matrix explains")
    elif not moving_camera:
        reasons_soft.append(f"stationary camera (median motion {par.motion:.4f} of the diagonal)")
    elif par.parallax < cfg.parallax_min:
        reasons_soft.append(f"rotation/zoom only: no parallax (homography residual {par.parallax:.4f} of the diagonal)")
    if tex < cfg.texture_min_fraction:
        reasons_soft.append(f"lack of texture ({tex:.0%} of cells textured)")
    if dominance > cfg.dominance_max:
        reasons_soft.append(f"dynamic dominance ({dominance:.0%} of pixels moving)")
    if reasons_soft:
        return HeuristicResult(Verdict("REJECT_SOFT", "; ".join(reasons_soft), scene), scores, cut_frames)
    return HeuristicResult(Verdict("ACCEPT", "Good candidate", scene), scores, cut_frames)


def _shrink(rgb: np.ndarray, max_side: int) -> np.ndarray:
    """RGB (H, W, 3) with max(H, W) <= max_side (INTER_AREA), never enlarged."""
    s = max_side / max(rgb.shape[:2])
    if s >= 1:
        return rgb
    return cv2.resize(rgb, (round(rgb.shape[1] * s), round(rgb.shape[0] * s)), interpolation=cv2.INTER_AREA)
