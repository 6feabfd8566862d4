"""Import a clip's keypoints and verified matches into a COLMAP database (one shared camera, one rig, one frame
per image, as COLMAP >= 3.12 requires) and let COLMAP compute its two-view geometries."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap

from stages.matches.io import MatchesData
from stages.sfm.mapper import colmap_log

_BAD_CONFIGS = (pycolmap.TwoViewGeometryConfiguration.UNDEFINED, pycolmap.TwoViewGeometryConfiguration.DEGENERATE)


def make_camera(
    width: int, height: int, k: np.ndarray | None = None, model: str = "SIMPLE_RADIAL", focal_factor: float = 1.2
) -> pycolmap.Camera:
    """The clip's shared camera. ``k``: known (3, 3) intrinsics in OUR convention (pixel centres at integers) ->
    PINHOLE with COLMAP's +0.5 principal point and a prior focal length; None -> ``model`` with focal
    ``focal_factor * max(width, height)`` and the principal point at the image centre."""
    if k is not None:
        params = [k[0, 0], k[1, 1], k[0, 2] + 0.5, k[1, 2] + 0.5]
        cam = pycolmap.Camera(model="PINHOLE", width=width, height=height, params=params)
        cam.has_prior_focal_length = True
        return cam
    f = focal_factor * max(width, height)
    params = {
        "SIMPLE_PINHOLE": [f, width / 2, height / 2],
        "PINHOLE": [f, f, width / 2, height / 2],
        "SIMPLE_RADIAL": [f, width / 2, height / 2, 0.0],
        "RADIAL": [f, width / 2, height / 2, 0.0, 0.0],
        "OPENCV": [f, f, width / 2, height / 2, 0.0, 0.0, 0.0, 0.0],
    }[model]
    return pycolmap.Camera(model=model, width=width, height=height, params=params)


def build_database(
    path: Path, data: MatchesData, camera: pycolmap.Camera, min_inliers: int = 15, log_path: Path | None = None
) -> list[int]:
    """Write cameras, rig, frames, images, keypoints and matches, then run COLMAP's geometric verification
    (which fills ``two_view_geometries`` with calibrated/uncalibrated/planar configurations and relative poses).
    Returns the image id of every frame, in frame order."""
    db = pycolmap.Database.open(str(path))
    try:
        cam_id = db.write_camera(camera)
        sensor = pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cam_id)
        rig = pycolmap.Rig()
        rig.add_ref_sensor(sensor)
        rig_id = db.write_rig(rig)
        ids = []
        for name, kp in zip(data.frames, data.keypoints, strict=True):
            image_id = db.write_image(pycolmap.Image(name=name, camera_id=cam_id))
            frame = pycolmap.Frame()
            frame.rig_id = rig_id
            frame.add_data_id(pycolmap.data_t(sensor, image_id))
            db.write_frame(frame)
            db.write_keypoints(image_id, np.ascontiguousarray(kp, dtype=np.float32))
            ids.append(image_id)
        for (i, j), m in data.matches.items():
            if len(m):
                db.write_matches(ids[i], ids[j], np.ascontiguousarray(m, dtype=np.uint32))
    finally:
        db.close()
    tvg = pycolmap.TwoViewGeometryOptions()
    tvg.compute_relative_pose = True
    tvg.min_num_inliers = min_inliers
    tvg.ransac.random_seed = 0  # COLMAP's default (-1) seeds from the clock: runs would differ
    with colmap_log(log_path or path.with_suffix(".log")):
        pycolmap.geometric_verification(str(path), two_view_geometry_options=tvg)
    return ids


def max_pair_inliers(path: Path) -> int:
    """Largest inlier count of a verified pair (any non-degenerate configuration): 0 when there is none."""
    db = pycolmap.Database.open(str(path))
    try:
        best = 0
        _, geoms = db.read_two_view_geometries()
        for g in geoms:
            if g.config not in _BAD_CONFIGS:
                best = max(best, len(g.inlier_matches))
        return best
    finally:
        db.close()
