"""Stable codes of the heuristic pre-filter's verdicts (the ``reason_code`` column), one per criterion
of the paper's prompt that the backend measures. The reason text beside a code carries the figures."""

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
