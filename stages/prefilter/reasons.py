"""Stable codes of the pre-filter's verdicts (the ``reason_code`` column): one per criterion of the paper's
prompt that the heuristic backend measures, and one per class of a VLM's verdict. The reason text beside a
code carries the figures."""

from __future__ import annotations

from enum import StrEnum


class ReasonCode(StrEnum):
    """Why a clip was rejected; ``ACCEPT`` for a good candidate."""

    ACCEPT = "prefilter.accept"
    SHOT_CUT = "prefilter.shot_cut"
    DISSOLVE = "prefilter.dissolve"
    SCREEN_RECORDING = "prefilter.screen_recording"
    MOTION_BLUR = "prefilter.motion_blur"
    OVERLAY = "prefilter.overlay"
    OBSTRUCTION = "prefilter.obstruction"
    MOTION_UNMEASURABLE = "prefilter.motion_unmeasurable"
    STATIONARY = "prefilter.stationary"
    ROTATION_ONLY = "prefilter.rotation_only"
    TEXTURELESS = "prefilter.textureless"
    REPETITIVE_TEXTURE = "prefilter.repetitive_texture"
    DYNAMIC_DOMINANCE = "prefilter.dynamic_dominance"
    VLM_REJECT_HARD = "prefilter.vlm_reject_hard"
    VLM_REJECT_SOFT = "prefilter.vlm_reject_soft"


#: What each rejection code means.
REASON_CODES = {
    str(ReasonCode.SHOT_CUT): "a hard cut between two shots (REJECT_HARD)",
    str(ReasonCode.DISSOLVE): "a gradual transition between two shots (REJECT_HARD)",
    str(ReasonCode.SCREEN_RECORDING): "flat pixels in few colours: a screen recording or graphics (REJECT_HARD)",
    str(ReasonCode.MOTION_BLUR): "edges lost along the motion (REJECT_HARD)",
    str(ReasonCode.OVERLAY): "static edges over a moving scene: a logo, caption or UI (REJECT_HARD)",
    str(ReasonCode.OBSTRUCTION): "frames that do not see the scene the frames around them share (REJECT_HARD)",
    str(ReasonCode.MOTION_UNMEASURABLE): "no frame pair shares enough verified matches to measure motion (REJECT_SOFT)",
    str(ReasonCode.STATIONARY): "the camera does not move (REJECT_SOFT)",
    str(ReasonCode.ROTATION_ONLY): "rotation or zoom without parallax (REJECT_SOFT)",
    str(ReasonCode.TEXTURELESS): "too few textured cells (REJECT_SOFT)",
    str(ReasonCode.REPETITIVE_TEXTURE): "most textured cells repeat nearby: repetitive texture (REJECT_SOFT)",
    str(ReasonCode.DYNAMIC_DOMINANCE): "moving objects cover most of the frame (REJECT_SOFT)",
    str(ReasonCode.VLM_REJECT_HARD): "a VLM backend answered REJECT_HARD (its reason is the row's)",
    str(ReasonCode.VLM_REJECT_SOFT): "a VLM backend answered REJECT_SOFT (its reason is the row's)",
}
