"""What the quality stage reads from upstream: the deepest ``scene/`` (cameras, depths, valid masks),
sfm's COLMAP ``sparse/`` model (points and tracks) and statistics from upstream manifest rows.

Nothing here decides anything: missing inputs give None / NaN, never a guess.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stages.base import StageError
from stages.common.layout import Scene, is_scene_dir, read_scene

log = logging.getLogger(__name__)

__all__ = ["QualityInputError", "SparseModel", "find_scene", "read_sparse", "upstream_stats"]

#: Stages holding a ``scene/`` artifact, deepest first.
SCENE_STAGES = ("consistency", "mvs", "sfm")

#: Feature name -> (upstream stage, candidate column names, first present wins).
UPSTREAM_COLUMNS: dict[str, tuple[str, tuple[str, ...]]] = {
    "sfm_registered_ratio": ("sfm", ("registered_ratio", "registration_ratio", "reg_ratio")),
    "sfm_fov_deg": ("sfm", ("fov_deg", "fov", "field_of_view_deg")),
    "sfm_distortion_ratio": ("sfm", ("distortion_ratio", "distortion")),
    "sfm_reproj_error": ("sfm", ("reprojection_error", "reproj_error", "mean_reprojection_error")),
    "sfm_track_length": ("sfm", ("mean_track_length", "track_length")),
    "consistency_valid_fraction": ("consistency", ("valid_fraction", "valid_pixel_fraction")),
}


class QualityInputError(StageError):
    """An upstream artifact the quality stage needs is missing or unreadable."""

    code = "missing_upstream"


@dataclass(frozen=True)
class SparseModel:
    """Sparse points of a COLMAP model, tied to the frames of a scene.

    ``points`` (M, 3) world; ``visibility`` (M, N) bool over the scene's frames; ``track_lengths`` (M,)
    observations per point (all images, also those not in the scene); ``errors`` (M,) pixels or NaN.
    """

    points: np.ndarray
    visibility: np.ndarray
    track_lengths: np.ndarray
    errors: np.ndarray


def find_scene(upstream_dirs: Mapping[str, Path]) -> tuple[str, Path]:
    """(stage, scene dir) of the deepest upstream stage whose artifact holds a ``scene/``."""
    for stage in SCENE_STAGES:
        d = upstream_dirs.get(stage)
        if d is not None and is_scene_dir(Path(d) / "scene"):
            return stage, Path(d) / "scene"
    raise QualityInputError(f"no upstream scene/ among {sorted(upstream_dirs)} (looked in {SCENE_STAGES})")


def load_scene(upstream_dirs: Mapping[str, Path], load_images: bool = False) -> tuple[str, Path, Scene]:
    """The deepest scene with cameras; depths and masks come from the deepest scene that has them."""
    stage, path = find_scene(upstream_dirs)
    scene = read_scene(path, load_images=load_images)
    if scene.depths is None or scene.masks is None:
        for s in SCENE_STAGES[SCENE_STAGES.index(stage) + 1 :]:
            d = upstream_dirs.get(s)
            if d is None or not is_scene_dir(Path(d) / "scene"):
                continue
            other = read_scene(Path(d) / "scene", load_images=False)
            if other.image_names == scene.image_names:
                scene.depths = scene.depths if scene.depths is not None else other.depths
                scene.masks = scene.masks if scene.masks is not None else other.masks
    return stage, path, scene


def read_sparse(sparse_dir: Path, image_names: list[str]) -> SparseModel | None:
    """Points and tracks of the COLMAP model in ``sparse_dir`` (None when absent); images are matched
    to the scene's frames by name (file name, then stem)."""
    if not (sparse_dir / "points3D.bin").is_file() and not (sparse_dir / "points3D.txt").is_file():
        return None
    import pycolmap

    try:
        rec = pycolmap.Reconstruction(str(sparse_dir))
    except Exception as exc:  # pycolmap raises plain RuntimeError / ValueError for corrupt models
        raise QualityInputError(f"cannot read COLMAP model {sparse_dir}: {exc}") from exc
    index = {n: i for i, n in enumerate(image_names)}
    index.update({Path(n).stem: i for i, n in enumerate(image_names)})
    frame_of = {}
    for image_id, image in rec.images.items():
        name = Path(image.name).name
        j = index.get(name, index.get(Path(name).stem))
        if j is not None:
            frame_of[image_id] = j
    ids = list(rec.points3D)
    pts = np.zeros((len(ids), 3))
    vis = np.zeros((len(ids), len(image_names)), dtype=bool)
    lengths = np.zeros(len(ids))
    errors = np.full(len(ids), np.nan)
    for m, pid in enumerate(ids):
        p = rec.points3D[pid]
        pts[m] = p.xyz
        elements = p.track.elements
        lengths[m] = len(elements)
        errors[m] = p.error if p.error >= 0 else np.nan
        for el in elements:
            j = frame_of.get(el.image_id)
            if j is not None:
                vis[m, j] = True
    return SparseModel(pts, vis, lengths, errors)


def _first(row: Mapping[str, Any], names: tuple[str, ...]) -> float | None:
    for n in names:
        v = row.get(n)
        if v is not None:
            try:
                return float(v)
            except (TypeError, ValueError):
                return None
    return None


def upstream_stats(upstream: Mapping[str, Mapping[str, Any]], n_registered: int) -> dict[str, float | None]:
    """Upstream statistics for the ``sfm_*`` / ``consistency_*`` features from manifest rows. A missing
    registered ratio is derived from ingest's frame count when that row exists."""
    out = {}
    for feat, (stage, names) in UPSTREAM_COLUMNS.items():
        out[feat] = _first(upstream.get(stage, {}), names)
    n_in = upstream.get("ingest", {}).get("n_frames")
    if out["sfm_registered_ratio"] is None and n_in:
        out["sfm_registered_ratio"] = n_registered / float(n_in)
    return out
