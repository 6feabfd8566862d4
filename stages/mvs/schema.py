"""Manifest schema of the ``mvs`` stage."""

from __future__ import annotations

import pyarrow as pa

from manifests.schema import register_schema

MVS = register_schema(
    "mvs",
    [
        pa.field("backend", pa.string()),  # "patchmatch" | "colmap"
        pa.field("device", pa.string()),  # torch device of the patchmatch backend ("cpu", "cuda"); "cuda" for colmap
        pa.field("n_frames", pa.int64()),  # frames of the sfm scene
        pa.field("n_with_depth", pa.int64()),  # frames with at least one depth pixel
        pa.field("mean_sources", pa.float64()),  # source views per frame
        pa.field("view_selection", pa.string()),  # "sparse" (covisibility) | "cameras" (baselines/angles)
        pa.field("depth_min", pa.float64()),  # median over frames of the searched z-depth range, scene units
        pa.field("depth_max", pa.float64()),
        pa.field("width", pa.int32()),
        pa.field("height", pa.int32()),
        pa.field("depth_fraction", pa.float64()),  # pixels with depth / all pixels, before consistency
        pa.field("masked_fraction", pa.float64()),  # pixels excluded as movable objects
        pa.field("median_cost", pa.float64()),  # median final cost (1 - NCC + geometric term) of pixels with depth
        pa.field("seconds_per_frame", pa.float64()),
    ],
)
