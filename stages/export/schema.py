"""Manifest schema of the ``export`` stage."""

from __future__ import annotations

import pyarrow as pa

from manifests.schema import register_schema

EXPORT = register_schema(
    "export",
    [
        pa.field("scene_name", pa.string()),  # directory name under the export root (unique per clip)
        pa.field("export_path", pa.string()),  # absolute path of the exported scene directory
        pa.field("shard_paths", pa.list_(pa.string())),  # absolute paths of this scene's WebDataset tar shards
        pa.field("frames_written", pa.int64()),
        pa.field("has_depth", pa.bool_()),
        pa.field("has_masks", pa.bool_()),
        pa.field("has_sparse", pa.bool_()),  # a COLMAP model was written to <scene>/sparse/
        pa.field("geometry_stage", pa.string()),  # the upstream stage whose scene was exported
    ],
)
