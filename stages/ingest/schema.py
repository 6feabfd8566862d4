"""Manifest schema of the ``ingest`` stage."""

from __future__ import annotations

import pyarrow as pa

from manifests.schema import register_schema

INGEST = register_schema(
    "ingest",
    [
        pa.field("source_kind", pa.string()),  # "video" | "images"
        pa.field("content_hash", pa.string()),  # sha256 of the source bytes (folder: of its image files)
        pa.field("fps", pa.float64()),  # source frame rate; null for image folders
        pa.field("duration", pa.float64()),  # seconds; null for image folders
        pa.field("codec", pa.string()),
        pa.field("rotation", pa.int32()),  # degrees applied to reach display orientation
        pa.field("n_source_frames", pa.int64()),
        pa.field("n_frames", pa.int64()),  # frames sampled and written
        pa.field("sample_fps", pa.float64()),  # effective sampling rate; null for image folders
        pa.field("source_width", pa.int32()),
        pa.field("source_height", pa.int32()),
        pa.field("width", pa.int32()),  # written frame size (first frame when sizes vary)
        pa.field("height", pa.int32()),
        pa.field("scale", pa.float64()),  # written / source size (first frame)
        pa.field("uniform_size", pa.bool_()),
        pa.field("calibration", pa.string()),  # the calibration file that came with the input (null: none)
    ],
)
