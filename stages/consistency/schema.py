"""Manifest schema of the ``consistency`` stage."""

from __future__ import annotations

import pyarrow as pa

from manifests.schema import register_schema

CONSISTENCY = register_schema(
    "consistency",
    [
        pa.field("n_frames", pa.int64()),
        pa.field("valid_fraction", pa.float64()),  # valid pixels / all pixels of the clip
        pa.field("frame_valid_min", pa.float64()),  # per-frame valid fraction: min, median, max
        pa.field("frame_valid_median", pa.float64()),
        pa.field("frame_valid_max", pa.float64()),
        pa.field("depth_fraction", pa.float64()),  # pixels that had depth before the check
        pa.field("min_agree", pa.int32()),  # neighbours required to agree (after capping by those available)
        pa.field("mean_neighbours", pa.float64()),
        pa.field("movers", pa.bool_()),  # movers seen upstream: min_agree raised to min_agree_with_movers
    ],
)
