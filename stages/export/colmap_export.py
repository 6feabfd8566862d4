"""The exported scene's COLMAP model: undistorted PINHOLE cameras matching the exported images.

The sfm stage's ``sparse/`` model may use a distorted camera model, other image names (ingest's) and,
in principle, another world frame than its ``scene/``. The exported model is rebuilt so that it agrees
with the exported layout exactly:

- one PINHOLE camera per distinct (K, width, height) of the exported frames, with COLMAP's
  pixel-corner convention: ``cx_colmap = cx_ours + 0.5`` (same for cy);
- images named like the exported images (``00000.png`` ...), posed with the exported
  camera-from-world matrices;
- 3D points of the sfm model mapped into the scene's world frame (a similarity estimated from the
  poses of the shared images; the identity when they already agree), observations undistorted through
  the sfm camera (``cam_from_img``) and re-expressed in the exported pinhole camera. Points seen by
  fewer than two exported frames are dropped.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stages.base import StageError
from stages.common.geometry import camera_centers

log = logging.getLogger(__name__)


class ColmapExportError(StageError):
    """The sfm model cannot be read or shares no image with the exported scene."""


@dataclass(frozen=True)
class SparseExport:
    """What was written: counts, and per kept 3D point the exported frame indices observing it."""

    n_points: int
    n_observations: int
    tracks: list[list[int]]
    mean_reprojection_px: float  # of the undistorted observations under the exported cameras


def find_model_dir(sparse: Path) -> Path | None:
    """The folder holding ``cameras.bin``/``images.bin`` (or ``.txt``): ``sparse/`` or ``sparse/0``."""
    for d in (sparse, sparse / "0"):
        if any((d / f"cameras{e}").is_file() and (d / f"images{e}").is_file() for e in (".bin", ".txt")):
            return d
    return None


def _similarity(model_poses: np.ndarray, scene_poses: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) with X_scene = s R X_model + t, from (M, 3, 4) camera-from-world poses of the same cameras
    in both frames (R from the rotations; s, t from the camera centres; s = 1 when the centres coincide)."""
    acc = sum(ps[:, :3].T @ pm[:, :3] for ps, pm in zip(scene_poses, model_poses, strict=True))
    u, _, vt = np.linalg.svd(acc)
    r = u @ np.diag([1.0, 1.0, np.sign(np.linalg.det(u @ vt))]) @ vt
    cm, cs = camera_centers(model_poses), camera_centers(scene_poses)
    dm, ds = cm - cm.mean(0), cs - cs.mean(0)
    denom = float((dm**2).sum())
    s = float((ds * (dm @ r.T)).sum() / denom) if denom > 1e-12 * max(1.0, float((cm**2).sum())) else 1.0
    t = cs.mean(0) - s * r @ cm.mean(0)
    return s, r, t


def build_sparse(
    model_dir: Path,
    model_names: list[str],
    exported_names: list[str],
    intrinsics: np.ndarray,
    cam_from_worlds: np.ndarray,
    sizes: list[tuple[int, int]],
) -> tuple[Any, SparseExport]:
    """Build the exported ``pycolmap.Reconstruction`` from the sfm model at ``model_dir``.

    ``model_names[i]``: the sfm model's image name of exported frame i; ``exported_names[i]``: its
    exported name; ``intrinsics`` (N, 3, 3) ours (pixel centres at integers); ``cam_from_worlds``
    (N, 3, 4) OpenCV; ``sizes[i]`` = (width, height). Returns (reconstruction, SparseExport).
    """
    import pycolmap

    try:
        src = pycolmap.Reconstruction(str(model_dir))
    except Exception as exc:  # pycolmap raises plain RuntimeError / ValueError on unreadable models
        raise ColmapExportError(f"{model_dir}: pycolmap cannot read the sfm model ({exc})") from exc
    by_name = {im.name: im for im in src.images.values() if im.has_pose}
    by_stem = {Path(n).stem: im for n, im in by_name.items()}
    src_of = [by_name.get(n) or by_stem.get(Path(n).stem) for n in model_names]
    shared = [i for i, im in enumerate(src_of) if im is not None]
    if not shared:
        raise ColmapExportError(f"{model_dir}: no registered image of the model is among the exported frames")
    model_poses = np.array([src_of[i].cam_from_world().matrix() for i in shared])
    s, r, t = _similarity(model_poses, cam_from_worlds[shared])
    if abs(s - 1.0) > 1e-9 or np.abs(r - np.eye(3)).max() > 1e-9 or np.abs(t).max() > 1e-9:
        log.info("sfm model and scene differ by a similarity (scale %.6g); points are mapped", s)

    rec = pycolmap.Reconstruction()
    frame_cam = _add_pinhole_cameras(rec, intrinsics, sizes)
    obs: list[dict[int, np.ndarray]] = [{} for _ in exported_names]
    for i in shared:
        obs[i] = _undistorted_observations(src, src_of[i], intrinsics[i])
    index_of = _add_images(rec, obs, exported_names, frame_cam, cam_from_worlds)
    point_ids = sorted({pid for o in obs for pid in o})
    tracks = _add_points(rec, src, point_ids, index_of, (s, r, t))
    rec.update_point_3d_errors()
    err = float(rec.compute_mean_reprojection_error()) if tracks else 0.0
    return rec, SparseExport(len(tracks), sum(len(f) for f in tracks), tracks, err)


def _add_pinhole_cameras(rec: Any, intrinsics: np.ndarray, sizes: list[tuple[int, int]]) -> list[int]:
    """Add one PINHOLE camera per distinct (K, width, height) of the exported frames to ``rec`` (COLMAP's
    pixel-corner convention); returns each frame's camera id."""
    import pycolmap

    cam_ids: dict[tuple, int] = {}
    frame_cam: list[int] = []
    for k, (w, h) in zip(intrinsics, sizes, strict=True):
        if abs(k[0, 1]) > 1e-9:
            log.warning("intrinsics skew %.3g dropped: COLMAP PINHOLE has no skew", k[0, 1])
        params = (float(k[0, 0]), float(k[1, 1]), float(k[0, 2]) + 0.5, float(k[1, 2]) + 0.5)
        key = (*params, int(w), int(h))
        if key not in cam_ids:
            cam_ids[key] = len(cam_ids) + 1
            cam = pycolmap.Camera(model="PINHOLE", width=int(w), height=int(h), params=list(params))
            cam.camera_id = cam_ids[key]
            rec.add_camera_with_trivial_rig(cam)
        frame_cam.append(cam_ids[key])
    return frame_cam


def _undistorted_observations(src: Any, im: Any, k: np.ndarray) -> dict[int, np.ndarray]:
    """The observations of the sfm model ``src``'s image ``im`` undistorted through its camera and expressed in
    the exported pinhole camera ``k`` (3, 3), ours: {point3D_id: (x, y)} in exported pixels, COLMAP's
    convention (finite ones only)."""
    pts = [(p.point3D_id, p.xy) for p in im.points2D if p.has_point3D()]
    if not pts:
        return {}
    xy = np.array([p[1] for p in pts], dtype=np.float64)
    norm = src.cameras[im.camera_id].cam_from_img(xy)
    px = norm @ k[:2, :2].T + (k[:2, 2] + 0.5)
    return {pid: px[j] for j, (pid, _) in enumerate(pts) if np.all(np.isfinite(px[j]))}


def _add_images(
    rec: Any,
    obs: list[dict[int, np.ndarray]],
    exported_names: list[str],
    frame_cam: list[int],
    cam_from_worlds: np.ndarray,
) -> list[dict[int, int]]:
    """Add the exported frames to ``rec`` as images ``1..N`` with their observations ``obs`` as keypoints
    (ordered by 3D point id) and their (3, 4) poses; returns per frame {point3D_id: keypoint index}."""
    import pycolmap

    keypoints: list[list[np.ndarray]] = [[] for _ in exported_names]
    index_of: list[dict[int, int]] = [{} for _ in exported_names]
    for i, o in enumerate(obs):
        for pid in sorted(o):
            index_of[i][pid] = len(keypoints[i])
            keypoints[i].append(o[pid])
    for i, name in enumerate(exported_names):
        kp = np.array(keypoints[i], dtype=np.float64).reshape(-1, 2)
        image = pycolmap.Image(name=name, keypoints=kp, camera_id=frame_cam[i], image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(np.asarray(cam_from_worlds[i], dtype=np.float64)))
    return index_of


def _add_points(
    rec: Any,
    src: Any,
    point_ids: list[int],
    index_of: list[dict[int, int]],
    similarity: tuple[float, np.ndarray, np.ndarray],
) -> list[list[int]]:
    """Add the sfm model ``src``'s 3D points ``point_ids`` that at least two exported frames observe to
    ``rec``, mapped into the scene's world frame by ``similarity`` (s, R, t); returns per point added the
    frame indices observing it."""
    import pycolmap

    s, r, t = similarity
    tracks: list[list[int]] = []
    for pid in point_ids:
        frames = [i for i in range(len(index_of)) if pid in index_of[i]]
        if len(frames) < 2:
            continue
        track = pycolmap.Track()
        for i in frames:
            track.add_element(i + 1, index_of[i][pid])
        p = src.points3D[pid]
        xyz = s * r @ np.asarray(p.xyz, dtype=np.float64) + t
        rec.add_point3D(xyz, track, np.asarray(p.color, dtype=np.uint8))
        tracks.append(frames)
    return tracks


def write_sparse(rec: Any, out_dir: Path) -> Path:
    """Write a reconstruction as a COLMAP binary model into ``out_dir`` (created)."""
    out_dir.mkdir(parents=True, exist_ok=True)
    rec.write_binary(str(out_dir))
    return out_dir
