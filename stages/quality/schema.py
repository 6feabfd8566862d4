"""Manifest schema of the ``quality`` stage: every geometric feature (float64, null when not
computable), the upstream statistics, and the classifier's verdict.

The feature columns are :data:`QUALITY_FEATURES`; they must equal the names of
``classifiers.features.FEATURE_SCHEMA`` (a test checks it; this module may not import classifiers).
"""

from __future__ import annotations

import pyarrow as pa

from manifests.schema import register_schema

#: Feature columns, in classifier order.
QUALITY_FEATURES = (
    "n_frames",
    "smooth_trans",
    "smooth_rot",
    "step_cv",
    "step_max_ratio",
    "rot_step_max_deg",
    "up_consistency",
    "up_spread_deg",
    "traj_linearity",
    "fov_deg",
    "focal_change",
    "n_points",
    "parallax_median_deg",
    "noise_fraction",
    "pca_linearity",
    "pca_planarity",
    "pca_scattering",
    "baseline_ratio",
    "track_length_mean",
    "reproj_error_mean",
    "depth_completeness",
    "valid_fraction",
    "depth_reproj_relerr",
    "depth_reproj_inlier",
    "sfm_registered_ratio",
    "sfm_fov_deg",
    "sfm_distortion_ratio",
    "sfm_reproj_error",
    "sfm_track_length",
    "consistency_valid_fraction",
)

QUALITY = register_schema(
    "quality",
    [
        pa.field("feature_schema_version", pa.int32()),
        *(pa.field(name, pa.float64()) for name in QUALITY_FEATURES),
        pa.field("scene_stage", pa.string()),  # upstream stage whose scene/ gave the cameras
        pa.field("scene_dir", pa.string()),  # that scene directory, relative to the workdir
        pa.field("scene_kind", pa.string()),  # "static" | "dynamic": which model was applied
        pa.field("classifier", pa.string()),  # "none" (rule checks only) | "ensemble"
        pa.field("model_id", pa.string()),  # hash of the model's model.json; null without a model
        pa.field("score", pa.float64()),  # ensemble score in [0, 1]; null without a model
        pa.field("score_xgboost", pa.float64()),
        pa.field("score_random_forest", pa.float64()),
        pa.field("score_catboost", pa.float64()),
        pa.field("accept", pa.bool_()),
        pa.field("failed_rules", pa.string()),  # "; "-joined rule failures, null when none
    ],
)
