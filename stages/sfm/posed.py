"""Reconstruction from given cameras: poses + intrinsics from an initialiser, points triangulated from the
database's verified matches, then (optionally) bundle adjustment from there."""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pycolmap

from stages.common.colmap_logs import colmap_log
from stages.sfm.init import Initialisation
from stages.sfm.mapper import MapperError, MapperParams, incremental_options


def reconstruct_from_poses(
    init: Initialisation,
    cameras: Sequence[pycolmap.Camera],
    names: Sequence[str],
    image_ids: Sequence[int],
    db: Path,
    image_dir: Path,
    params: MapperParams,
    refine: bool,
    log_path: Path,
) -> pycolmap.Reconstruction:
    """Frames the initialiser knows, with its camera-from-world poses (OpenCV axes) and the clip's ``cameras``
    as in the database (one shared camera, id 1, or one per frame, ids 1..N in frame order, each with its
    own rig); triangulated, then bundle-adjusted when ``refine`` (intrinsics too when
    ``params.refine_intrinsics``)."""
    rec = pycolmap.Reconstruction()
    for k, camera in enumerate(cameras, start=1):
        cam = pycolmap.Camera(
            model=camera.model, width=camera.width, height=camera.height, params=np.asarray(camera.params), camera_id=k
        )
        rec.add_camera(cam)
        rig = pycolmap.Rig(rig_id=k)
        rig.add_ref_sensor(cam.sensor_id)
        rec.add_rig(rig)
    for q in np.nonzero(init.known)[0]:
        iid = int(image_ids[q])
        cam_id = q + 1 if len(cameras) > 1 else 1
        pose = init.cam_from_worlds[q]
        frame = pycolmap.Frame(frame_id=iid, rig_id=cam_id)
        frame.add_data_id(pycolmap.data_t(rec.cameras[cam_id].sensor_id, iid))
        frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(pose[:, :3]), pose[:, 3])
        rec.add_frame(frame)
        rec.add_image(pycolmap.Image(name=names[q], camera_id=cam_id, image_id=iid, frame_id=iid))
    opts = incremental_options(params)
    # COLMAP leaves out tracks seen by two images only; with two frames that is every track
    opts.triangulation.ignore_two_view_tracks = int(np.count_nonzero(init.known)) > 2
    with tempfile.TemporaryDirectory(prefix="sfm-posed-") as tmp, colmap_log(log_path):
        try:
            rec = pycolmap.triangulate_points(rec, str(db), str(image_dir), tmp, True, opts, False)
            if refine:
                # poses first with the intrinsics held, then the points again from the adjusted poses, then
                # the intrinsics too: an initialiser's errors in poses and focal length do not trade off
                _adjust(rec, params, intrinsics=False)
                if params.refine_intrinsics:
                    rec = pycolmap.triangulate_points(rec, str(db), str(image_dir), tmp, True, opts, False)
                    _adjust(rec, params, intrinsics=True)
        except Exception as exc:
            raise MapperError(f"triangulation from given poses failed: {exc}") from exc
    return rec


def _adjust(rec: pycolmap.Reconstruction, params: MapperParams, intrinsics: bool) -> None:
    """Bundle-adjust ``rec`` in place: poses and points, and focal length and distortion when ``intrinsics``."""
    ba = pycolmap.BundleAdjustmentOptions()
    ba.refine_focal_length = intrinsics
    ba.refine_extra_params = intrinsics
    ba.refine_principal_point = False
    ba.ceres.solver_options.num_threads = params.num_threads  # Ceres's default: every core
    pycolmap.bundle_adjustment(rec, ba)
