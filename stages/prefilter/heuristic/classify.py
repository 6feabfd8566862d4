"""The heuristic backend: measure what the paper's prompt asks about, then apply its rules in order.

Step 1 (REJECT_HARD): shot cuts and dissolves, non-physical content (screen recording / UI), severe
motion blur, heavy static overlay, a physical obstruction of the lens. Step 2 (REJECT_SOFT): stationary
camera, rotation/zoom only (no parallax), lack of texture, repetitive texture, dynamic dominance. Step 3:
Static / Dynamic.
Every score is returned (manifest columns), every threshold comes from
:class:`~stages.prefilter.stage.Config`, and every reason has a :class:`~stages.prefilter.reasons.ReasonCode`.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from stages.prefilter.frames import common_size, to_gray
from stages.prefilter.heuristic import blur, dynamics, overlay, parallax, synthetic_content, texture
from stages.prefilter.heuristic.parallax import ParallaxScores
from stages.prefilter.heuristic.transitions import Transitions, find_transitions
from stages.prefilter.prompt import Verdict
from stages.prefilter.reasons import ReasonCode

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class HeuristicResult:
    verdict: Verdict
    scores: dict[str, Any]  # manifest columns
    cut_frames: list[int]  # source frame indices (videos) or ingest frame positions (folders)
    codes: tuple[ReasonCode, ...]  # one per reason of the verdict, in its order


@dataclass(frozen=True)
class _Measures:
    """What the rules read, each as its manifest column describes it (:meth:`scores`); ``box``: the overlay's
    bounding box (None without one); ``scene``: step 3's answer."""

    tr: Transitions
    flat: float
    palette: int
    screen: bool
    par: ParallaxScores
    moving_camera: bool
    blur_ratio: float
    blur_moving_frames: int
    overlay: float
    box: Any
    textured: float
    repetitive: float
    moving_fraction: float
    dominance: float
    scene: str

    def scores(self) -> dict[str, Any]:
        return {
            **self.tr.scores,
            "flat_fraction": self.flat,
            "palette_colours": self.palette,
            "blur_ratio": self.blur_ratio,
            "blur_moving_frames": self.blur_moving_frames,
            "overlay_fraction": self.overlay,
            "camera_motion": self.par.motion,
            "parallax": self.par.parallax,
            "parallax_pairs": self.par.n_pairs,
            "textured_fraction": self.textured,
            "repetitive_fraction": self.repetitive,
            "moving_fraction": self.moving_fraction,
            "dynamic_dominance": self.dominance,
        }


def classify(
    cfg: Any, frames: list[np.ndarray], entries: list[dict[str, Any]], source: str, source_kind: str
) -> HeuristicResult:
    """Scores and verdict for one clip. ``frames``: ingest RGB frames; ``cfg``: the prefilter Config."""
    m = _measure(cfg, frames, source, source_kind)
    scores, cut_frames = m.scores(), m.tr.cut_frames
    hard = _hard_reasons(cfg, m, source_kind)
    if hard:
        return _result("REJECT_HARD", hard, m.scene, scores, cut_frames)
    soft = _soft_reasons(cfg, m)
    if soft:
        return _result("REJECT_SOFT", soft, m.scene, scores, cut_frames)
    return _result("ACCEPT", [(ReasonCode.ACCEPT, "Good candidate")], m.scene, scores, cut_frames)


def _measure(cfg: Any, frames: list[np.ndarray], source: str, source_kind: str) -> _Measures:
    """Every measurement the rules read, on the frames brought to one size (parallax of a photo collection
    on each photo at its own size)."""
    own_size = frames
    frames = common_size(frames)
    gray = [to_gray(f, cfg.work_side) for f in frames]

    tr = find_transitions(cfg, source, source_kind, frames)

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
        overlay.overlay_fraction(
            gray, persist=cfg.overlay_persist, max_std=cfg.overlay_max_std, min_isotropy=cfg.overlay_min_isotropy
        )
        if moving_camera
        else (0.0, None)
    )
    tex = texture.textured_fraction(gray, min_eig=cfg.texture_min_eig)
    rep = texture.repetitive_fraction(gray, min_ncc=cfg.repetition_min_ncc, min_eig=cfg.texture_min_eig)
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
    return _Measures(
        tr, flat, palette, screen, par, moving_camera, ratio, n_moving, ov, box, tex, rep, dyn_q, dominance, scene
    )


def _hard_reasons(cfg: Any, m: _Measures, source_kind: str) -> list[tuple[ReasonCode, str]]:
    """Step 1 (REJECT_HARD): the reasons that hold, in the prompt's order."""
    tr, cut_frames = m.tr, m.tr.cut_frames
    hard: list[tuple[ReasonCode, str]] = []
    if cut_frames and (source_kind == "video" or cfg.cut_reject_folders):
        hard.append((ReasonCode.SHOT_CUT, f"shot cuts at source frames {cut_frames}"))
    if tr.dissolves:
        spans = ", ".join(f"{a}-{b}" for a, b in tr.dissolves)
        hard.append((ReasonCode.DISSOLVE, f"dissolve (gradual transition between two shots) over frames {spans}"))
    if m.screen:
        hard.append(
            (
                ReasonCode.SCREEN_RECORDING,
                f"screen recording / graphics ({m.flat:.0%} flat pixels, {m.palette} colours)",
            )
        )
    if m.blur_moving_frames >= cfg.blur_min_frames and m.blur_ratio < cfg.blur_max_ratio:
        hard.append((ReasonCode.MOTION_BLUR, f"severe motion blur (gradient ratio {m.blur_ratio:.2f} along motion)"))
    if m.overlay >= cfg.overlay_max_fraction:
        hard.append((ReasonCode.OVERLAY, f"static overlay covering {m.overlay:.1%} of the frame at {m.box}"))
    for a, b in tr.obstructions:
        text = f"obstruction: frames {a}-{b} do not see the scene the frames around them share"
        hard.append((ReasonCode.OBSTRUCTION, text))
    return hard


def _soft_reasons(cfg: Any, m: _Measures) -> list[tuple[ReasonCode, str]]:
    """Step 2 (REJECT_SOFT): the reasons that hold, in the prompt's order."""
    par = m.par
    soft: list[tuple[ReasonCode, str]] = []
    if par.n_pairs == 0:
        # nothing was measured: no frame pair shares enough verified matches (SIFT fails the two Sacre-Coeur
        # photos of LightGlue's demo, and so does the matches stage): not evidence of a still camera
        soft.append(
            (
                ReasonCode.MOTION_UNMEASURABLE,
                "camera motion unmeasurable: no two frames share 15 matches a fundamental matrix explains",
            )
        )
    elif not m.moving_camera:
        soft.append((ReasonCode.STATIONARY, f"stationary camera (median motion {par.motion:.4f} of the diagonal)"))
    elif par.parallax < cfg.parallax_min:
        soft.append(
            (
                ReasonCode.ROTATION_ONLY,
                f"rotation/zoom only: no parallax (homography residual {par.parallax:.4f} of the diagonal)",
            )
        )
    if m.textured < cfg.texture_min_fraction:
        soft.append((ReasonCode.TEXTURELESS, f"lack of texture ({m.textured:.0%} of cells textured)"))
    if m.repetitive >= cfg.repetition_max_fraction:
        text = f"repetitive texture ({m.repetitive:.0%} of textured cells repeat nearby: ambiguous matches)"
        soft.append((ReasonCode.REPETITIVE_TEXTURE, text))
    if m.dominance > cfg.dominance_max:
        soft.append((ReasonCode.DYNAMIC_DOMINANCE, f"dynamic dominance ({m.dominance:.0%} of pixels moving)"))
    return soft


def _result(
    classification: str,
    reasons: list[tuple[ReasonCode, str]],
    scene: str,
    scores: dict[str, Any],
    cut_frames: list[int],
) -> HeuristicResult:
    verdict = Verdict(classification, "; ".join(text for _, text in reasons), scene)
    return HeuristicResult(verdict, scores, cut_frames, tuple(code for code, _ in reasons))


def _shrink(rgb: np.ndarray, max_side: int) -> np.ndarray:
    """RGB (H, W, 3) with max(H, W) <= max_side (INTER_AREA), never enlarged."""
    s = max_side / max(rgb.shape[:2])
    if s >= 1:
        return rgb
    return cv2.resize(rgb, (round(rgb.shape[1] * s), round(rgb.shape[0] * s)), interpolation=cv2.INTER_AREA)
