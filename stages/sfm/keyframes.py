"""Keyframes for the incremental mapper on videos, and the registration of every other frame against them.

The incremental mapper's cost grows faster than the clip: each registration runs a local bundle adjustment
and the global adjustments grow with the model. Neighbouring frames of a video mostly see the same points, so
the mapper maps a subset that still overlaps strongly; then each other frame is registered against that model
by absolute pose (COLMAP's PnP RANSAC on its 2D-3D correspondences), its observations are triangulated, tracks
are completed and merged, and one round of global adjustment with re-triangulation joins everything. The stage's robust
refinement and its checks then run on the result as on any model.

Selection walks the clip greedily. From keyframe ``a`` the next one is the farthest frame ``c <= a + max_gap``
that still shares most of ``a``'s points and is matched to ``a`` directly (the keyframe mapper sees only the
pairs between keyframes, and KLT matches link neighbouring frames only); when no frame qualifies, ``a + 1``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from stages.matches.features import Pair
from stages.matches.tracks import build_tracks


@dataclass(frozen=True)
class KeyframeParams:
    """``min_frames``: shorter clips are mapped whole; ``max_gap``: most frames from one keyframe to the next;
    ``min_covisibility``: share of a keyframe's tracked keypoints whose track reaches the next keyframe;
    ``min_matches``: verified matches the two keyframes must share directly; ``max_share``: when more of the
    clip's frames than this qualify as keyframes, the clip is mapped whole: the saving would be small, and
    skipping single frames can cost accuracy (docs/benchmarks.md)."""

    min_frames: int = 10
    max_gap: int = 4
    min_covisibility: float = 0.6
    min_matches: int = 100
    max_share: float = 0.9


def covisibility(tracks_a: np.ndarray, tracks_b: np.ndarray) -> float:
    """Share of frame a's tracks (sorted unique track ids) that frame b observes too."""
    if not len(tracks_a):
        return 0.0
    return np.intersect1d(tracks_a, tracks_b, assume_unique=True).size / len(tracks_a)


def select_keyframes(
    n_keypoints: Sequence[int], matches: dict[Pair, np.ndarray], p: KeyframeParams
) -> list[int] | None:
    """Indices of the keyframes of an ordered clip (the first and last frame always among them), or None when
    more than ``p.max_share`` of the frames would be one (or the clip is shorter than ``p.min_frames``)."""
    n = len(n_keypoints)
    if n < max(3, p.min_frames) or p.max_gap < 2:
        return None
    _, track_id, _ = build_tracks(n_keypoints, matches)
    ends = np.cumsum(n_keypoints)
    seen = [np.unique(t[t >= 0]) for t in np.split(track_id, ends[:-1])]  # each frame's tracks
    keys = [0]
    while keys[-1] < n - 1:
        a = keys[-1]
        nxt = a + 1
        for c in range(a + 2, min(a + p.max_gap, n - 1) + 1):
            direct = len(matches.get((a, c), ()))
            if direct >= p.min_matches and covisibility(seen[a], seen[c]) >= p.min_covisibility:
                nxt = c
        keys.append(nxt)
    return keys if len(keys) <= p.max_share * n else None


def register_remaining(
    db_path: Path, rec: pycolmap.Reconstruction, options: pycolmap.IncrementalPipelineOptions, passes: int = 3
) -> int:
    """Register, in place, every image of the database that ``rec`` lacks (absolute pose against ``rec``'s
    points, then triangulation of its observations), in id order, up to ``passes`` sweeps over the ones that
    failed; then complete and merge tracks, re-triangulate, and run one round of global adjustment (with
    ``options``' intrinsics refinement flags: a given calibration stays fixed). Returns the number of images
    still unregistered."""
    database = pycolmap.Database.open(str(db_path))
    try:
        cache_options = pycolmap.DatabaseCacheOptions()
        cache_options.min_num_matches = options.min_num_matches
        cache_options.ignore_watermarks = options.ignore_watermarks
        cache = pycolmap.DatabaseCache.create(database, cache_options)
        mapper = pycolmap.IncrementalMapper(cache)
        mapper.begin_reconstruction(rec)
        mapper_options, tri_options = options.get_mapper(), options.get_triangulation()
        registered = set(rec.reg_image_ids())
        todo = sorted(i for i in cache.images if i not in registered)
        for _ in range(passes):
            failed = []
            for image_id in todo:
                if mapper.register_next_image(mapper_options, image_id):
                    mapper.triangulate_image(tri_options, image_id)
                else:
                    failed.append(image_id)
            if len(failed) == len(todo):
                break
            todo = failed
        mapper.complete_and_merge_tracks(tri_options)
        mapper.retriangulate(tri_options)
        mapper.iterative_global_refinement(
            1,
            options.ba_global_max_refinement_change,
            mapper_options,
            options.get_global_bundle_adjustment(),
            tri_options,
        )
        mapper.end_reconstruction(False)
    finally:
        database.close()
    return len(todo)
