"""KITTI odometry: ``calib.txt`` (rectified 3x4 projections P0..P3) + ``poses.txt`` (camera-to-world of cam 0).

``poses.txt`` line i is T_world_cam0 for frame i (row-major 3x4, metres, world = first camera frame). The
rectified cameras share cam 0's rotation; camera k sits at offset K^-1 P_k[:, 3] in its own frame, so
cam_k_from_world = [I | K^-1 P_k[:, 3]] @ cam0_from_world. The image folder picks k: ``image_0``/``image_l``
-> 0, ``image_1``/``image_r`` -> 1, ``image_2`` -> 2, ``image_3`` -> 3. No depth.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from annotate.gt.base import (
    GTError,
    ReaderOptions,
    frame_sizes,
    limit,
    list_images,
    load_images,
    make_extra,
    output_names,
    rigid_from_c2w,
)
from stages.common.calib_files import KITTI_IMAGE_DIRS, parse_kitti_projections
from stages.common.layout import Scene

logger = logging.getLogger(__name__)

NAME = "kitti"
DESCRIPTION = "KITTI odometry: calib.txt (P0..P3) + poses.txt (camera-to-world) + image_0|image_l"


def detect(src: Path) -> bool:
    return (src / "calib.txt").is_file() and (src / "poses.txt").is_file()


def parse_calib(path: Path) -> list[np.ndarray]:
    """``calib.txt`` -> projection matrices [P0, P1, ...], each (3, 4); 'P0:' prefixes optional."""
    try:
        return parse_kitti_projections(path.read_text())
    except ValueError as exc:
        raise GTError(f"{path}: {exc}") from None


def parse_poses(path: Path) -> np.ndarray:
    """``poses.txt`` -> (N, 3, 4) camera-to-world (world_from_cam0)."""
    rows = [line.split() for line in path.read_text().splitlines() if line.strip()]
    if not rows or any(len(r) != 12 for r in rows):
        raise GTError(f"{path}: every line must hold 12 numbers (a row-major 3x4 matrix)")
    return np.array(rows, dtype=np.float64).reshape(-1, 3, 4)


def read(src: Path, options: ReaderOptions) -> Scene:
    """Read one KITTI odometry sequence folder (one camera's images)."""
    if not detect(src):
        raise GTError(f"{src}: needs calib.txt and poses.txt")
    found = [d for d in KITTI_IMAGE_DIRS if (src / d).is_dir()]
    if not found:
        raise GTError(f"{src}: no image folder (one of {sorted(KITTI_IMAGE_DIRS)})")
    img_dir = src / found[0]
    cam_index = KITTI_IMAGE_DIRS[found[0]]
    projections = parse_calib(src / "calib.txt")
    if cam_index >= len(projections):
        raise GTError(f"{src / 'calib.txt'}: no P{cam_index} for {img_dir.name}")
    p = projections[cam_index]
    k = p[:, :3].copy()
    offset = np.linalg.solve(k, p[:, 3])  # camera k's position offset, in its own frame
    cam0_from_world = rigid_from_c2w(parse_poses(src / "poses.txt"))
    images = list_images(img_dir)
    idx = []
    for i, path in enumerate(images):
        j = int(path.stem) if path.stem.isdigit() else i
        if j >= len(cam0_from_world):
            raise GTError(f"{path}: frame {j} has no line in poses.txt ({len(cam0_from_world)} lines)")
        idx.append(j)
    n = limit(len(images), options)
    images, idx = images[:n], idx[:n]
    cams = cam0_from_world[idx].copy()
    cams[:, :, 3] += offset
    decoded = load_images(images, options)
    return Scene(
        image_names=output_names([q.stem for q in images]),
        cam_from_worlds=cams,
        intrinsics=np.repeat(k[None], n, axis=0),
        images=decoded,
        sources=[q.name for q in images],
        image_sizes=frame_sizes(images, decoded),
        extra=make_extra(
            NAME,
            src,
            intrinsics="gt",
            poses="gt",
            depth="none",
            pose_scale="metric",
            notes=["poses from GPS/INS; the street may contain moving objects"],
            camera_index=cam_index,
        ),
    )
