"""Run pycolmap's incremental or global mapper on a database; the largest model wins.

COLMAP's glog output goes to a file in the clip's artifact directory (``colmap.log``)."""

from __future__ import annotations

import logging
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pycolmap

from stages.base import StageError
from stages.common.colmap_logs import colmap_log
from stages.sfm.keyframes import register_remaining

log = logging.getLogger(__name__)


class MapperError(StageError):
    """pycolmap raised while mapping."""


class CalibrationChangedError(MapperError):
    """A model's camera no longer has the intrinsics that were given as known (a mapper or an adjustment
    refined what it was told to hold: a pipeline bug, not a property of the clip)."""


@dataclass(frozen=True)
class MapperParams:
    """``kind``: "incremental" or "global"; ``refine_intrinsics``: BA refines focal length and distortion (the
    principal point stays fixed unless ``refine_principal_point``); ``num_threads``; ``seed`` for RANSAC;
    ``min_tri_angle`` of the incremental initial pair (degrees); ``max_runtime_s`` of one mapper run;
    ``init_trials``: initial pairs the incremental mapper tries per model (COLMAP's 200 makes a failing clip
    spin for minutes); ``init_max_forward_motion``: largest share of an initial pair's baseline along the
    viewing direction (COLMAP's 0.95 refuses every pair of a car driving straight ahead, KITTI);
    ``global_ba_growth``: the model grows by this factor (frames and points) between two global bundle
    adjustments (COLMAP: 1.1); ``ba_skip_redundant_points``: global adjustments leave out 3D points whose
    images are already covered by others (COLMAP's ``ba_global_ignore_redundant_points3D``); the last two
    make long clips' mapping faster at the same accuracy (docs/benchmarks.md)."""

    kind: str = "incremental"
    refine_intrinsics: bool = True
    refine_principal_point: bool = False
    num_threads: int = 1
    seed: int = 0
    min_tri_angle: float = 16.0
    max_runtime_s: float = 300.0
    init_trials: int = 10
    init_max_forward_motion: float = 1.0
    global_ba_growth: float = 1.4
    ba_skip_redundant_points: bool = True


def incremental_options(p: MapperParams) -> pycolmap.IncrementalPipelineOptions:
    o = pycolmap.IncrementalPipelineOptions()
    o.num_threads = p.num_threads
    o.random_seed = p.seed
    o.multiple_models = True
    o.extract_colors = False
    o.ba_refine_focal_length = p.refine_intrinsics
    o.ba_refine_extra_params = p.refine_intrinsics
    o.ba_refine_principal_point = p.refine_principal_point
    o.mapper.init_min_tri_angle = p.min_tri_angle
    o.max_runtime_seconds = int(p.max_runtime_s)
    o.init_num_trials = p.init_trials
    o.mapper.init_max_forward_motion = p.init_max_forward_motion
    o.ba_global_frames_ratio = p.global_ba_growth
    o.ba_global_points_ratio = p.global_ba_growth
    o.mapper.ba_global_ignore_redundant_points3D = p.ba_skip_redundant_points
    return o


def global_options(p: MapperParams) -> pycolmap.GlobalPipelineOptions:
    o = pycolmap.GlobalPipelineOptions()
    o.num_threads = p.num_threads
    o.random_seed = p.seed
    o.multiple_models = True
    # GLOMAP's bundle adjustment refines focal length and distortion unless told otherwise: a given
    # calibration must stay as given (KITTI's calib.txt came back 6.8-8.2 % off before this)
    ba = o.mapper.bundle_adjustment
    ba.refine_focal_length = p.refine_intrinsics
    ba.refine_extra_params = p.refine_intrinsics
    ba.refine_principal_point = p.refine_principal_point
    return o


@dataclass
class MapperRun:
    """What :func:`run_mapper` produced: ``models``, largest (most registered images) first, empty if none;
    ``n_keyframes``: how many keyframes the largest model was first mapped on, None when it was mapped on
    every frame (no keyframes, the global mapper, or the fallback's whole-clip model was kept)."""

    models: list[pycolmap.Reconstruction]
    n_keyframes: int | None = None


def run_mapper(
    db: Path, image_dir: Path, p: MapperParams, log_path: Path, keyframes: Sequence[str] | None = None
) -> MapperRun:
    """Map the clip in ``db``.

    ``keyframes`` (image names; incremental mapper only, the global one maps every frame): the mapper maps
    those, then every other frame is registered against the largest model (:mod:`stages.sfm.keyframes`). When
    some frame stays unregistered the whole clip is mapped again without keyframes, and the model with more
    registered frames is kept (the keyframe model on a tie)."""
    if p.kind != "incremental" or not keyframes:
        return MapperRun(_map(db, image_dir, p, log_path, None))
    recs = _map(db, image_dir, p, log_path, keyframes)
    left = None
    if recs:
        with colmap_log(log_path):
            try:
                left = register_remaining(db, recs[0], incremental_options(p))
            except Exception as exc:  # pycolmap raises plain RuntimeError/ValueError
                raise MapperError(f"registering the frames between keyframes failed: {exc}") from exc
        if left == 0:
            return MapperRun(recs, len(keyframes))
    log.info("keyframe model left %s frames unregistered; mapping every frame", "all" if left is None else left)
    full = _map(db, image_dir, p, log_path, None)
    if recs and (not full or recs[0].num_reg_images() >= full[0].num_reg_images()):
        return MapperRun(recs, len(keyframes))
    return MapperRun(full)


def _map(
    db: Path, image_dir: Path, p: MapperParams, log_path: Path, image_names: Sequence[str] | None
) -> list[pycolmap.Reconstruction]:
    with tempfile.TemporaryDirectory(prefix="sfm-") as tmp, colmap_log(log_path):
        try:
            if p.kind == "global":
                models = pycolmap.global_mapping(str(db), str(image_dir), tmp, global_options(p))
            else:
                o = incremental_options(p)
                if image_names:
                    o.image_names = list(image_names)
                models = pycolmap.incremental_mapping(str(db), str(image_dir), tmp, o)
        except Exception as exc:  # pycolmap raises plain RuntimeError/ValueError
            raise MapperError(f"{p.kind} mapper failed: {exc}") from exc
    recs = list(models.values())
    recs.sort(key=lambda r: r.num_reg_images(), reverse=True)
    return recs


def check_calibration_kept(rec: pycolmap.Reconstruction, given: Sequence[pycolmap.Camera]) -> None:
    """Raise :class:`CalibrationChangedError` when a camera of ``rec`` has other parameters than the given
    camera of its id (ids 1..n in the order of ``given``, as :func:`stages.sfm.database.build_database`
    writes them). Run on every model whose intrinsics were known: a given calibration is a label the
    pipeline must pass on unchanged (the global mapper once refined KITTI's by 6.8-8.2 %)."""
    for camera_id, cam in rec.cameras.items():
        want = np.asarray(given[camera_id - 1].params, dtype=np.float64)
        got = np.asarray(cam.params, dtype=np.float64)
        if want.shape != got.shape or not np.allclose(got, want, rtol=1e-12, atol=1e-9):
            raise CalibrationChangedError(
                f"camera {camera_id}: given intrinsics {want.tolist()}, the model has {got.tolist()}"
            )
