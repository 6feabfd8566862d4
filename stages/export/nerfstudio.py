"""nerfstudio's ``transforms.json`` of an exported scene.

nerfstudio reads per-frame pinhole intrinsics (``fl_x, fl_y, cx, cy, w, h``, pixel centres at +0.5, as in
``intrinsics.npy``), an OpenGL camera-to-world ``transform_matrix`` (x right, y up, z backward) and
paths relative to the file. Depth is the scene's float32 z-depth EXR (0 = invalid), in the scale of the
translations: nerfstudio reads it through OpenCV (an EXR-enabled build, ``OPENCV_IO_ENABLE_OPENEXR=1``)
and multiplies it by its ``depth_unit_scale_factor`` (1e-3 by default, for millimetre PNGs; give 1.0).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

__all__ = ["TRANSFORMS_FILE", "gl_camera_to_world", "transforms", "write_transforms"]

TRANSFORMS_FILE = "transforms.json"
_FLIP_YZ = np.diag([1.0, -1.0, -1.0, 1.0])


def gl_camera_to_world(cam_from_world: np.ndarray) -> np.ndarray:
    """(N, 4, 4) OpenGL camera-to-world matrices of (N, 3, 4) OpenCV camera-from-world poses."""
    cams = np.asarray(cam_from_world, dtype=np.float64)
    rot_t = np.transpose(cams[:, :, :3], (0, 2, 1))
    out = np.zeros((len(cams), 4, 4))
    out[:, :3, :3] = rot_t
    out[:, :3, 3] = -np.einsum("nij,nj->ni", rot_t, cams[:, :, 3])
    out[:, 3, 3] = 1.0
    return out @ _FLIP_YZ


def transforms(
    image_names: list[str],
    sizes: list[tuple[int, int]],
    intrinsics: np.ndarray,
    cam_from_worlds: np.ndarray,
    has_depth: bool,
) -> dict:
    """The ``transforms.json`` dict. ``sizes``: per frame (width, height) in pixels; ``intrinsics``: (N, 3,
    3) pixels, pixel centres at +0.5; ``cam_from_worlds``: (N, 3, 4) OpenCV camera-from-world."""
    c2w = gl_camera_to_world(cam_from_worlds)
    frames = []
    for name, (w, h), k, m in zip(image_names, sizes, np.asarray(intrinsics, dtype=np.float64), c2w, strict=True):
        frame = {
            "file_path": f"images/{name}",
            "fl_x": float(k[0, 0]),
            "fl_y": float(k[1, 1]),
            "cx": float(k[0, 2]),
            "cy": float(k[1, 2]),
            "w": int(w),
            "h": int(h),
            "transform_matrix": m.tolist(),
        }
        if has_depth:
            frame["depth_file_path"] = f"depths/{Path(name).stem}.exr"
        frames.append(frame)
    return {"camera_model": "OPENCV", "frames": frames}


def write_transforms(scene_dir: Path, image_names: list[str], sizes: list[tuple[int, int]]) -> Path:
    """Write ``<scene_dir>/transforms.json`` from the scene's own ``intrinsics.npy`` and
    ``cam_from_worlds.npy`` (so it describes exactly the cameras the files hold)."""
    meta = transforms(
        image_names,
        sizes,
        np.load(scene_dir / "intrinsics.npy"),
        np.load(scene_dir / "cam_from_worlds.npy"),
        (scene_dir / "depths").is_dir(),
    )
    path = scene_dir / TRANSFORMS_FILE
    path.write_text(json.dumps(meta, indent=1))
    return path
