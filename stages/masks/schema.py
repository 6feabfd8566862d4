"""Manifest schema of the ``masks`` stage (per-frame movable-object masks)."""

from __future__ import annotations

import pyarrow as pa

from manifests.schema import register_schema

MASKS = register_schema(
    "masks",
    [
        pa.field("backend", pa.string()),  # motion | grounding_dino | gt
        pa.field("n_frames", pa.int32()),
        pa.field("masked_fraction", pa.float64()),  # mean over frames of the masked share of pixels
        pa.field("masked_fraction_max", pa.float64()),  # largest per-frame share
        pa.field("n_people_boxes", pa.int32()),  # HOG boxes (motion) / detections (grounding_dino)
    ],
)
