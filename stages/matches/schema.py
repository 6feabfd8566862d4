"""Manifest schema of the ``matches`` stage."""

from __future__ import annotations

import pyarrow as pa

from manifests.schema import register_schema

MATCHES = register_schema(
    "matches",
    [
        pa.field("n_frames", pa.int64()),
        pa.field("ordered", pa.bool_()),  # frames treated as a temporal sequence
        pa.field("pair_strategy", pa.string()),  # "exhaustive" | "sequential+retrieval"
        pa.field("pairs", pa.int64()),  # pairs matched
        pa.field("verified_pairs", pa.int64()),  # pairs that passed geometric verification
        pa.field("matches", pa.int64()),  # verified matches over all pairs
        pa.field("keypoints", pa.int64()),  # keypoints over all frames, all backends
        pa.field("tracks", pa.int64()),  # consistent tracks (>= 2 observations)
        pa.field("mean_track_length", pa.float64()),  # observations per track
        pa.field("inconsistent_tracks", pa.int64()),  # tracks holding two keypoints of one frame
        pa.field("backends", pa.string()),  # comma-separated backends that ran
        pa.field("backend_seconds", pa.string()),  # JSON {backend: seconds}
        pa.field("verify_seconds", pa.float64()),
        pa.field("masked", pa.bool_()),  # movable-object masks were applied
    ],
)
