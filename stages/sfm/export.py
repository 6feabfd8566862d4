"""Write a reconstruction's registered frames as a unified-layout scene: undistorted images, PINHOLE intrinsics
(in memory our convention, pixel centres at integers: K_ours = K_colmap with cx, cy minus 0.5; the written
``intrinsics.npy`` is COLMAP's and vggt-omega's +0.5, see stages.common.layout), camera-from-world poses
(OpenCV axes), ingest's frame names and source keys."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from stages.base import StageError
from stages.common.layout import Scene, write_scene
from stages.common.threads import thread_map
from stages.sfm.checks import cam_from_world


class ExportError(StageError):
    """A registered frame's image cannot be read back from ingest's frames."""


#: pycolmap camera models cv2.undistort can invert, and how their extra params map to cv2's (k1, k2, p1, p2, k3).
_CV_DIST = {
    "SIMPLE_PINHOLE": lambda p: np.zeros(5),
    "PINHOLE": lambda p: np.zeros(5),
    "SIMPLE_RADIAL": lambda p: np.array([p[3], 0, 0, 0, 0]),
    "RADIAL": lambda p: np.array([p[3], p[4], 0, 0, 0]),
    "OPENCV": lambda p: np.array([p[4], p[5], p[6], p[7], 0]),
}


def pinhole_ours(camera: pycolmap.Camera) -> np.ndarray:
    """(3, 3) pinhole K of a camera, our convention (principal point minus 0.5)."""
    return np.array(
        [
            [camera.focal_length_x, 0.0, camera.principal_point_x - 0.5],
            [0.0, camera.focal_length_y, camera.principal_point_y - 0.5],
            [0.0, 0.0, 1.0],
        ]
    )


def undistort_maps(camera: pycolmap.Camera) -> tuple[np.ndarray, np.ndarray] | None:
    """(H, W) float32 x and y source maps from ``camera``'s pinhole image into its distorted one; None
    without distortion."""
    dist = _CV_DIST[camera.model.name](np.asarray(camera.params))
    if not np.any(dist):
        return None
    k = pinhole_ours(camera)
    mx, my = cv2.initUndistortRectifyMap(k, dist, None, k, (camera.width, camera.height), cv2.CV_32FC1)
    return mx, my


def export_scene(
    target: Path,
    rec: pycolmap.Reconstruction,
    names: Sequence[str],
    sources: Sequence[str | int],
    image_ids: Sequence[int],
    frames_dir: Path,
    extra: dict[str, object],
    threads: int = 2,
) -> int:
    """Write the registered frames (in frame order) to ``target``; returns how many. Frames are read,
    undistorted and written on ``threads`` threads."""
    reg = set(rec.reg_image_ids())
    keep = [q for q, iid in enumerate(image_ids) if iid in reg]
    maps = {cid: undistort_maps(cam) for cid, cam in rec.cameras.items()}

    def load(q: int) -> np.ndarray:
        bgr = cv2.imread(str(frames_dir / names[q]), cv2.IMREAD_COLOR)
        if bgr is None:
            raise ExportError(f"{frames_dir / names[q]}: cannot read the frame")
        rgb = cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)
        m = maps[rec.images[image_ids[q]].camera_id]
        return rgb if m is None else cv2.remap(rgb, m[0], m[1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)

    images = thread_map(load, keep, threads)
    poses = [cam_from_world(rec.images[image_ids[q]]) for q in keep]
    ks = [pinhole_ours(rec.cameras[rec.images[image_ids[q]].camera_id]) for q in keep]
    scene = Scene(
        image_names=[names[q] for q in keep],
        cam_from_worlds=np.array(poses).reshape(-1, 3, 4),
        intrinsics=np.array(ks).reshape(-1, 3, 3),
        images=images,
        sources=[sources[q] for q in keep],
        extra=extra,
    )
    write_scene(target, scene, threads)
    return len(keep)
