"""Manifest schema of the ``sfm`` stage."""

from __future__ import annotations

import pyarrow as pa

from manifests.schema import register_schema

SFM = register_schema(
    "sfm",
    [
        pa.field("mapper", pa.string()),  # "incremental" | "global" | "two-view" | "initialiser" (seeded cameras)
        pa.field("init", pa.string()),  # "essential" | "feed-forward:<backend>"
        pa.field("init_reason", pa.string()),  # why the initialiser ran: always | few_inliers | mapper_failed |
        # mapper_disagrees | focal_unobservable (null: it did not)
        pa.field("intrinsics_source", pa.string()),  # "estimated" | "input" (the input's calibration) | "reference"
        pa.field("focal_source", pa.string()),  # estimated | input | reference | initialiser (its prior, held)
        pa.field("focal_prior_px", pa.float64()),  # the initialiser's focal length the model started from
        pa.field("initialiser_rotation_deg", pa.float64()),  # largest relative-rotation change from the
        # initialiser's cameras to the model
        pa.field("initialiser_focal_change", pa.float64()),  # |focal / prior - 1| under initialiser_focal_bound
        pa.field("n_cameras", pa.int64()),  # 1: one shared camera; n_frames: one per frame (a photo collection)
        pa.field("n_frames", pa.int64()),
        pa.field("n_registered", pa.int64()),
        pa.field("registered_ratio", pa.float64()),
        pa.field("n_models", pa.int64()),  # models the mapper produced (the largest is kept)
        pa.field("n_keyframes", pa.int64()),  # keyframes the kept model was first mapped on (null: every frame)
        pa.field("fov_deg", pa.float64()),  # field of view along the longer image side
        pa.field("focal_px", pa.float64()),  # mean of fx, fy (median over the cameras when one per frame)
        pa.field("distortion_ratio", pa.float64()),  # |r_distorted - r_undistorted| / r at the image corner
        pa.field("mean_reprojection_error", pa.float64()),  # pixels
        pa.field("median_parallax_deg", pa.float64()),  # median over points of the widest triangulation angle
        pa.field("homography_ratio", pa.float64()),  # median H/F inlier ratio of verified pairs (~1: rotation only)
        pa.field("n_points", pa.int64()),
        pa.field("n_observations", pa.int64()),
        pa.field("mean_track_length", pa.float64()),
        pa.field("pair_consistency", pa.float64()),  # share of verified pairs whose two-view pose agrees with the model
        pa.field("movers", pa.bool_()),  # movers seen upstream (the other mapper cross-checks the model)
        pa.field("mapper_agreement", pa.float64()),  # pairs agreeing with the other mapper (null: not run)
        pa.field("witness_coverage", pa.float64()),  # share of the model's frames the other mapper registered too
        pa.field("rotation_uncertainty_deg", pa.float64()),  # largest predicted RMS rotation error of a frame
        pa.field("direction_uncertainty_deg", pa.float64()),  # same, translation direction
        pa.field("focal_sensitivity", pa.float64()),  # error rise at a 25 % wrong focal (null: focal given)
        pa.field("focal_uncertainty_pct", pa.float64()),  # largest predicted RMS focal error, % (null: focal given)
        pa.field("refine_dropped_share", pa.float64()),  # observations the robust final refinement dropped
        pa.field("failed_check", pa.string()),  # name of the first failed check (rejected rows)
        pa.field("failed_value", pa.float64()),
        pa.field("checks", pa.string()),  # JSON {check: value}
        pa.field("mapper_seconds", pa.float64()),
    ],
)
