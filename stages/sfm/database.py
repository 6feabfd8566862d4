"""Import a clip's keypoints and verified matches into a COLMAP database (one shared camera, or one camera per
frame for a photo collection; a rig per camera and one frame per image, as COLMAP >= 3.12 requires), with
two-view geometries written from the matches stage's own verification (default) or computed by COLMAP's
geometric verification.

Our own geometries: every verified pair keeps all its matches (the matches stage's USAC fundamental-matrix
inliers at 1.5 px) and that F. A pair whose homography explains more than ``max_h_ratio`` of them (COLMAP's
``max_H_inlier_ratio``) is PLANAR_OR_PANORAMIC, with a homography fitted to its matches, as COLMAP would
label it; every other pair is UNCALIBRATED. The incremental mapper reads only the matches (it re-estimates
its initial pair); the global mapper decomposes F (through the camera's K) or H into relative poses.
COLMAP's own verification re-runs LO-RANSAC for F and H on matches that are already verified, and on a
planar pair keeps only the homography's inliers, which costs time and matches (docs/benchmarks.md)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np
import pycolmap

from stages.common.colmap_logs import colmap_log
from stages.common.cv_rng import seed_for_pair
from stages.common.usac import find_homography
from stages.matches.io import MatchesData

_BAD_CONFIGS = (pycolmap.TwoViewGeometryConfiguration.UNDEFINED, pycolmap.TwoViewGeometryConfiguration.DEGENERATE)


def make_camera(
    width: int,
    height: int,
    k: np.ndarray | None = None,
    model: str = "SIMPLE_RADIAL",
    focal_factor: float = 1.2,
    focal: float | None = None,
) -> pycolmap.Camera:
    """The clip's shared camera. ``k``: known (3, 3) intrinsics in OUR convention (pixel centres at integers) ->
    PINHOLE with COLMAP's +0.5 principal point and a prior focal length; None -> ``model`` with focal
    ``focal`` pixels (default ``focal_factor * max(width, height)``) and the principal point at the image
    centre."""
    if k is not None:
        params = [k[0, 0], k[1, 1], k[0, 2] + 0.5, k[1, 2] + 0.5]
        cam = pycolmap.Camera(model="PINHOLE", width=width, height=height, params=params)
        cam.has_prior_focal_length = True
        return cam
    f = focal if focal is not None else focal_factor * max(width, height)
    params = {
        "SIMPLE_PINHOLE": [f, width / 2, height / 2],
        "PINHOLE": [f, f, width / 2, height / 2],
        "SIMPLE_RADIAL": [f, width / 2, height / 2, 0.0],
        "RADIAL": [f, width / 2, height / 2, 0.0, 0.0],
        "OPENCV": [f, f, width / 2, height / 2, 0.0, 0.0, 0.0, 0.0],
    }[model]
    return pycolmap.Camera(model=model, width=width, height=height, params=params)


def build_database(
    path: Path,
    data: MatchesData,
    cameras: pycolmap.Camera | Sequence[pycolmap.Camera],
    min_inliers: int = 15,
    log_path: Path | None = None,
    two_view: Literal["matches", "colmap"] = "matches",
    max_h_ratio: float = 0.8,
) -> list[int]:
    """Write cameras, rigs, frames, images, keypoints and matches, then the two-view geometries: ``two_view =
    "matches"`` from the matches stage's verification (module doc; pairs under ``min_inliers`` left out),
    ``"colmap"`` by COLMAP's geometric verification (calibrated / uncalibrated / planar configurations and
    relative poses). ``cameras``: the clip's one shared camera (camera id 1), or one per frame in frame
    order (camera ids 1..N, each the reference sensor of its own rig, as COLMAP models a photo collection).
    Returns the image id of every frame, in frame order."""
    per_frame = not isinstance(cameras, pycolmap.Camera)
    cams = list(cameras) if per_frame else [cameras]  # type: ignore[arg-type]
    if per_frame and len(cams) != len(data.frames):
        raise ValueError(f"{len(cams)} cameras for {len(data.frames)} frames")
    db = pycolmap.Database.open(str(path))
    try:
        sensors = []
        for cam in cams:
            cam_id = db.write_camera(cam)
            sensor = pycolmap.sensor_t(pycolmap.SensorType.CAMERA, cam_id)
            rig = pycolmap.Rig()
            rig.add_ref_sensor(sensor)
            sensors.append((cam_id, sensor, db.write_rig(rig)))
        ids = []
        for q, (name, kp) in enumerate(zip(data.frames, data.keypoints, strict=True)):
            cam_id, sensor, rig_id = sensors[q if per_frame else 0]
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
        if two_view == "matches":
            for (i, j), g in own_two_view_geometries(data, min_inliers, max_h_ratio).items():
                db.write_two_view_geometry(ids[i], ids[j], g)
    finally:
        db.close()
    if two_view == "colmap":
        colmap_verification(path, min_inliers, log_path or path.with_suffix(".log"))
    return ids


def colmap_verification(path: Path, min_inliers: int, log_path: Path) -> None:
    """Fill the database's two-view geometries with COLMAP's geometric verification of its matches (with
    relative poses), seeded so that the same matches give the same geometries."""
    tvg = pycolmap.TwoViewGeometryOptions()
    tvg.compute_relative_pose = True
    tvg.min_num_inliers = min_inliers
    tvg.ransac.random_seed = 0  # COLMAP's default (-1) seeds from the clock: runs would differ
    with colmap_log(log_path):
        pycolmap.geometric_verification(str(path), two_view_geometry_options=tvg)


def own_two_view_geometries(
    data: MatchesData, min_inliers: int = 15, max_h_ratio: float = 0.8, h_max_error: float = 4.0
) -> dict[tuple[int, int], pycolmap.TwoViewGeometry]:
    """COLMAP two-view geometries of the verified pairs (frame-index keys) from the matches stage's own
    verification; see the module doc. ``h_max_error``: pixels, the homography's RANSAC threshold (COLMAP's
    default verification threshold)."""
    stored = {(int(t["i"]), int(t["j"])): t for t in data.two_view}
    out = {}
    for (i, j), m in data.matches.items():
        t = stored.get((i, j))
        if len(m) < min_inliers or t is None or t.get("F") is None:
            continue
        g = pycolmap.TwoViewGeometry()
        g.inlier_matches = np.ascontiguousarray(m, dtype=np.uint32)
        g.F = np.asarray(t["F"], dtype=np.float64)
        g.config = pycolmap.TwoViewGeometryConfiguration.UNCALIBRATED
        if float(t.get("h_ratio", 0.0)) > max_h_ratio:
            p1 = data.keypoints[i][m[:, 0]].astype(np.float64)
            p2 = data.keypoints[j][m[:, 1]].astype(np.float64)
            seed_for_pair(i, j)
            h, _ = find_homography(p1, p2, h_max_error)
            if h is not None and h.shape == (3, 3):
                g.H = h
                g.config = pycolmap.TwoViewGeometryConfiguration.PLANAR_OR_PANORAMIC
        out[(i, j)] = g
    return out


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
