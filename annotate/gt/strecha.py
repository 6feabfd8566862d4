"""Strecha et al. (CVPR 2008) dense multi-view benchmark: ``.camera`` files or the converted ``cameras.json``.

``NNNN.jpg.camera`` (full resolution): K (3 rows), 3 distortion coefficients, R (3 rows, camera-to-world
rotation), C (camera centre in world, metres), then ``W H``; so x_cam = R^T (X - C). The images may have
been resized after calibration: K is rescaled to the image size with c' = (c + 0.5) s - 0.5.

``gt/cameras.json`` (this project's shared-data conversion, already for the PNGs): per frame ``image``,
``K``, ``R_world_to_cam``, ``t_world_to_cam`` (x_cam = R X + t), ``width``, ``height``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from annotate.gt.base import (
    GTError,
    ReaderOptions,
    check_image_sizes,
    find_image,
    first_dir,
    frame_sizes,
    image_size,
    limit,
    load_images,
    make_extra,
    natural_key,
    output_names,
    read_numbers,
)
from stages.common.geometry import scale_intrinsics
from stages.common.layout import Scene

logger = logging.getLogger(__name__)

NAME = "strecha"
DESCRIPTION = "Strecha benchmark: *.camera files (full-res, rescaled to the images) or gt/cameras.json"


def _camera_files(src: Path) -> list[Path]:
    # at most three levels deep, so pointing SRC at a large folder stays cheap
    files = [p for pat in ("*.camera", "*/*.camera", "*/*/*.camera") for p in src.glob(pat) if p.is_file()]
    return sorted(files, key=lambda p: natural_key(p.name))


def _image_dir(src: Path) -> Path:
    return first_dir(src, ("images", "image", "img")) or src


def detect(src: Path) -> bool:
    """Strecha when ``.camera`` files are present (cameras.json alone is shared with other formats)."""
    return bool(_camera_files(src))


def parse_camera_file(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, tuple[int, int]]:
    """One ``.camera`` file -> (K (3, 3) px, distortion (3,), R_world_from_cam (3, 3), C_world (3,), (W, H))."""
    v = read_numbers(path)
    if v.size != 26:
        raise GTError(f"{path}: expected 26 numbers (K, 3 distortion, R, C, W H), found {v.size}")
    k = v[0:9].reshape(3, 3)
    return k, v[9:12], v[12:21].reshape(3, 3), v[21:24], (int(v[24]), int(v[25]))


def _from_camera_files(src: Path, options: ReaderOptions) -> Scene:
    files = _camera_files(src)
    img_dir = _image_dir(src)
    stems = [Path(p.name[: -len(".camera")]).stem for p in files]
    paths = []
    for f, stem in zip(files, stems, strict=True):
        img = find_image(img_dir, stem)
        if img is None:
            raise GTError(f"{f}: no image with stem {stem!r} in {img_dir}")
        paths.append(img)
    n = limit(len(files), options)
    files, stems, paths = files[:n], stems[:n], paths[:n]
    images = load_images(paths, options)
    ks, cams, dists = [], [], []
    for i, f in enumerate(files):
        k, dist, r_c2w, c, (w, h) = parse_camera_file(f)
        iw, ih = (images[i].shape[1], images[i].shape[0]) if images is not None else image_size(paths[i])
        ks.append(scale_intrinsics(k, iw / w, ih / h))
        r = r_c2w.T
        cams.append(np.concatenate([r, (-r @ c)[:, None]], axis=1))
        dists.append(dist)
    dist_all = np.array(dists)
    notes = ["intrinsics rescaled from the .camera resolution with c' = (c + 0.5) s - 0.5"]
    return Scene(
        image_names=output_names(stems),
        cam_from_worlds=np.array(cams),
        intrinsics=np.array(ks),
        images=images,
        sources=[p.name for p in paths],
        image_sizes=frame_sizes(paths, images),
        extra=make_extra(
            NAME,
            src,
            intrinsics="gt",
            poses="gt",
            depth="none",
            pose_scale="metric",
            distortion=None if not np.any(dist_all) else {"model": "strecha", "params": dist_all.tolist()},
            notes=notes,
            strecha_source="camera",
        ),
    )


def _from_json(src: Path, path: Path, options: ReaderOptions) -> Scene:
    try:
        frames = json.loads(path.read_text())["frames"]
        frames = sorted(frames, key=lambda f: natural_key(str(f["image"])))
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise GTError(f"{path}: not a cameras.json with a 'frames' list ({exc})") from exc
    frames = frames[: limit(len(frames), options)]
    img_dir = _image_dir(src)
    paths, ks, cams, sizes = [], [], [], []
    for f in frames:
        p = img_dir / f["image"]
        if not p.is_file():
            raise GTError(f"{path}: image {f['image']} not found in {img_dir}")
        paths.append(p)
        ks.append(np.array(f["K"], dtype=np.float64))
        r = np.array(f["R_world_to_cam"], dtype=np.float64)
        t = np.array(f["t_world_to_cam"], dtype=np.float64)
        cams.append(np.concatenate([r, t[:, None]], axis=1))
        if "width" in f and "height" in f:
            sizes.append((int(f["width"]), int(f["height"])))
    images = load_images(paths, options)
    if len(sizes) == len(frames):
        check_image_sizes(images, sizes, str(path))
    return Scene(
        image_names=output_names([p.stem for p in paths]),
        cam_from_worlds=np.array(cams),
        intrinsics=np.array(ks),
        images=images,
        sources=[p.name for p in paths],
        image_sizes=frame_sizes(paths, images),
        extra=make_extra(
            NAME, src, intrinsics="gt", poses="gt", depth="none", pose_scale="metric", strecha_source="json"
        ),
    )


def read(src: Path, options: ReaderOptions) -> Scene:
    """Read a Strecha case folder (``images/`` + ``gt/cameras.json`` and/or ``*.camera`` files)."""
    json_path = next((p for p in (src / "gt" / "cameras.json", src / "cameras.json") if p.is_file()), None)
    use = options.strecha_source
    if use == "auto":
        use = "json" if json_path is not None else "camera"
    if use == "json":
        if json_path is None:
            raise GTError(f"{src}: no gt/cameras.json")
        return _from_json(src, json_path, options)
    if not _camera_files(src):
        raise GTError(f"{src}: no *.camera files")
    return _from_camera_files(src, options)
