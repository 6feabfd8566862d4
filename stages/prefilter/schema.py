"""Manifest schema of the ``prefilter`` stage (the paper's VLM pre-filter schema plus the backend's scores)."""

from __future__ import annotations

import pyarrow as pa

from manifests.schema import register_schema

PREFILTER = register_schema(
    "prefilter",
    [
        pa.field("classification", pa.string()),  # ACCEPT | REJECT_HARD | REJECT_SOFT
        pa.field("verdict_reason", pa.string()),  # the backend's reason (also the row's reason when rejected)
        pa.field("reason_codes", pa.list_(pa.string())),  # every reason's code, in the reason's order (heuristic)
        pa.field("scene_dynamics", pa.string()),  # Static | Dynamic
        pa.field("backend", pa.string()),  # heuristic | openai | transformers
        pa.field("model", pa.string()),  # VLM model name / path; null for heuristic
        pa.field("n_frames_sent", pa.int32()),  # frames shown to a VLM; null for heuristic
        pa.field("attempts", pa.int32()),  # requests made (openai)
        pa.field(
            "cut_frames", pa.list_(pa.int64())
        ),  # first frame of each new shot: source index (video) or ingest position
        pa.field("n_cuts", pa.int32()),
        pa.field("cut_score_max", pa.float64()),  # flow-compensated grey residual of the worst pair, 0-255
        pa.field("cut_score_margin", pa.float64()),  # largest non-cut pair score / cut_min_score
        pa.field("cut_candidates", pa.int32()),  # pairs past the residual bar, before the scene-continuity test
        pa.field("cut_colour_jump_min", pa.float64()),  # smallest colour jump (across / within) of a confirmed cut
        pa.field("n_dissolves", pa.int32()),
        pa.field("n_obstructions", pa.int32()),  # refuted cuts whose nearest frames did not see the scene
        pa.field("flat_fraction", pa.float64()),  # pixels with exactly zero gradient (median over frames)
        pa.field("palette_colours", pa.int32()),  # 5-bit colours covering 99 % of pixels (median)
        pa.field("blur_ratio", pa.float64()),  # gradient energy along / across the motion (median over moving frames)
        pa.field("blur_moving_frames", pa.int32()),
        pa.field("overlay_fraction", pa.float64()),  # area of static-edge boxes / image area (moving camera only)
        pa.field("camera_motion", pa.float64()),  # median tracked-point displacement / image diagonal
        pa.field("parallax", pa.float64()),  # LMedS-homography residual on F-inliers / image diagonal
        pa.field("parallax_pairs", pa.int32()),
        pa.field("textured_fraction", pa.float64()),  # share of 16-px cells with a corner
        pa.field("repetitive_fraction", pa.float64()),  # share of textured 32-px cells whose corner patch repeats
        pa.field("moving_fraction", pa.float64()),  # per-frame independently moving pixels (configured quantile)
        pa.field("dynamic_dominance", pa.float64()),  # median per-frame moving fraction
    ],
    version=3,
)
