"""Write a reconstruction's registered frames as a unified-layout scene: undistorted images, PINHOLE intrinsics
in OUR convention (pixel centres at integers: K_ours = K_colmap with cx, cy minus 0.5), camera-from-world poses
(OpenCV axes), ingest's frame names and source keys."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np
import pycolmap

from stages.common.layout import Scene, write_scene
from stages.sfm.checks import cam_from_world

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


def undistort(rgb: np.ndarray, camera: pycolmap.Camera) -> np.ndarray:
    """(H, W, 3) image of ``camera`` resampled to its pinhole (same K, no distortion), bilinear."""
    dist = _CV_DIST[camera.model.name](np.asarray(camera.params))
    if not np.any(dist):
        return rgb
    k = pinhole_ours(camera)
    mx, my = cv2.initUndistortRectifyMap(k, dist, None, k, (camera.width, camera.height), cv2.CV_32FC1)
    return cv2.remap(rgb, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT)


def export_scene(
    target: Path,
    rec: pycolmap.Reconstruction,
    names: Sequence[str],
    sources: Sequence[str | int],
    image_ids: Sequence[int],
    frames_dir: Path,
    extra: dict[str, object],
) -> int:
    """Write the registered frames (in frame order) to ``target``; returns how many."""
    reg = set(rec.reg_image_ids())
    keep = [q for q, iid in enumerate(image_ids) if iid in reg]
    images, poses, ks = [], [], []
    for q in keep:
        im = rec.images[image_ids[q]]
        cam = rec.cameras[im.camera_id]
        bgr = cv2.imread(str(frames_dir / names[q]), cv2.IMREAD_COLOR)
        images.append(undistort(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB), cam))
        poses.append(cam_from_world(im))
        ks.append(pinhole_ours(cam))
    scene = Scene(
        image_names=[names[q] for q in keep],
        cam_from_worlds=np.array(poses).reshape(-1, 3, 4),
        intrinsics=np.array(ks).reshape(-1, 3, 3),
        images=images,
        sources=[sources[q] for q in keep],
        extra=extra,
    )
    write_scene(target, scene)
    return len(keep)
