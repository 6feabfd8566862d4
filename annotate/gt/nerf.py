"""instant-ngp / nerfstudio ``transforms.json``.

Each frame's ``transform_matrix`` is camera-to-world in OpenGL camera axes (x right, y up, z backward):
c2w_cv = c2w_gl @ diag(1, -1, -1, 1), then inverted to camera-from-world. Intrinsics (``fl_x, fl_y, cx, cy,
w, h`` or ``camera_angle_x``) are global or per frame, with the principal point in the pixel-corner
convention of COLMAP (colmap2nerf copies COLMAP's values), so 0.5 px is subtracted. Distortion
coefficients (k1..k4, p1, p2) are kept in the meta; images are NOT undistorted. Frames named in
``frames_without_image.txt`` or whose image file is missing are skipped. Poses are an SfM reference known
up to a similarity of the world.
"""

from __future__ import annotations

import json
import logging
import math
from pathlib import Path

import numpy as np

from annotate.gt.base import (
    GTError,
    ReaderOptions,
    frame_sizes,
    image_size,
    limit,
    load_images,
    make_extra,
    natural_key,
    output_names,
    rigid_from_c2w,
)
from stages.common.geometry import scale_intrinsics
from stages.common.layout import Scene

logger = logging.getLogger(__name__)

NAME = "nerf-transforms"
DESCRIPTION = "instant-ngp/nerfstudio transforms.json (OpenGL camera-to-world, Sim(3) reference poses)"

_GL_TO_CV_4 = np.diag([1.0, -1.0, -1.0, 1.0])
_DIST_KEYS = ("k1", "k2", "k3", "k4", "p1", "p2")


def detect(src: Path) -> bool:
    return (src / "transforms.json").is_file()


def _resolve(src: Path, file_path: str) -> Path | None:
    p = src / file_path
    if p.is_file():
        return p
    if not p.suffix:  # NeRF-synthetic style paths omit the extension
        for suffix in (".png", ".jpg", ".jpeg"):
            if p.with_suffix(suffix).is_file():
                return p.with_suffix(suffix)
    return None


def _intrinsics(meta: dict, frame: dict) -> tuple[np.ndarray, tuple[int, int], dict[str, float]]:
    """(K (3, 3) px, pixel centres at integers; (w, h); distortion) from frame keys, else global keys."""

    def get(key: str) -> float | None:
        v = frame.get(key, meta.get(key))
        return None if v is None else float(v)

    w, h = get("w"), get("h")
    if w is None or h is None:
        raise GTError("transforms.json: image size 'w' and 'h' are required")
    fx, fy = get("fl_x"), get("fl_y")
    if fx is None:
        ax = get("camera_angle_x")
        if ax is None:
            raise GTError("transforms.json: needs fl_x or camera_angle_x")
        fx = 0.5 * w / math.tan(0.5 * ax)
    if fy is None:
        ay = get("camera_angle_y")
        fy = 0.5 * h / math.tan(0.5 * ay) if ay is not None else fx
    cx, cy = get("cx"), get("cy")
    cx = w / 2 if cx is None else cx
    cy = h / 2 if cy is None else cy
    k = np.array([[fx, 0.0, cx - 0.5], [0.0, fy, cy - 0.5], [0.0, 0.0, 1.0]])
    dist = {key: v for key in _DIST_KEYS if (v := get(key)) is not None}
    return k, (round(w), round(h)), dist


def read(src: Path, options: ReaderOptions) -> Scene:
    """Read a folder holding ``transforms.json`` and the images it names."""
    path = src / "transforms.json"
    try:
        meta = json.loads(path.read_text())
        frames = list(meta["frames"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise GTError(f"{path}: not a transforms.json with a 'frames' list ({exc})") from exc
    skip_file = src / "frames_without_image.txt"
    skip = {ln.strip() for ln in skip_file.read_text().splitlines() if ln.strip()} if skip_file.is_file() else set()
    kept, n_listed, n_missing = [], 0, 0
    for f in frames:
        fp = str(f.get("file_path", ""))
        if fp in skip or fp.removeprefix("./") in skip:
            n_listed += 1
            continue
        img = _resolve(src, fp)
        if img is None:
            n_missing += 1
            continue
        kept.append((img, f))
    if n_listed or n_missing:
        logger.info("%s: skipped %d frames listed without image, %d with a missing file", path, n_listed, n_missing)
    if not kept:
        raise GTError(f"{path}: no frame has an image")
    kept.sort(key=lambda x: natural_key(str(x[0].relative_to(src))))
    kept = kept[: limit(len(kept), options)]
    paths = [p for p, _ in kept]
    images = load_images(paths, options)
    ks, sizes, dists = zip(*(_intrinsics(meta, f) for _, f in kept), strict=True)
    ks_arr = np.array(ks)
    for i, p in enumerate(paths):  # images resized after calibration (e.g. images_2/): rescale K
        iw, ih = (images[i].shape[1], images[i].shape[0]) if images is not None else image_size(p)
        w, h = sizes[i]
        if (iw, ih) != (w, h):
            ks_arr[i] = scale_intrinsics(ks_arr[i], iw / w, ih / h)
    c2w_gl = np.array([np.asarray(f["transform_matrix"], dtype=np.float64) for _, f in kept])
    if c2w_gl.shape[1:] == (3, 4):
        c2w_gl = np.concatenate([c2w_gl, np.broadcast_to([0.0, 0.0, 0.0, 1.0], (len(kept), 1, 4))], axis=1)
    if c2w_gl.shape[1:] != (4, 4):
        raise GTError(f"{path}: transform_matrix must be 4x4")
    model = str(meta.get("camera_model", "OPENCV"))
    shared = all(d == dists[0] for d in dists)
    distortion = None
    if any(any(d.values()) for d in dists):
        distortion = {"model": model, "params": dists[0] if shared else list(dists)}
    return Scene(
        image_names=output_names([p.stem for p in paths]),
        cam_from_worlds=rigid_from_c2w(c2w_gl @ _GL_TO_CV_4),
        intrinsics=ks_arr,
        images=images,
        sources=[p.name for p in paths],
        image_sizes=frame_sizes(paths, images),
        extra=make_extra(
            NAME,
            src,
            intrinsics="reference",
            poses="reference",
            depth="none",
            pose_scale="sim3",
            distortion=distortion,
            images_undistorted=distortion is None,
            notes=[
                "c2w_cv = transform_matrix @ diag(1, -1, -1, 1), inverted",
                "principal point shifted by -0.5 px (pixel-corner -> pixel-centre convention)",
                f"skipped {n_listed} frames listed without image and {n_missing} with a missing file",
            ],
            skipped_frames=n_listed + n_missing,
        ),
    )
