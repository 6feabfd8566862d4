"""COLMAP sparse models (text or binary), read with ``pycolmap.Reconstruction``.

Registered images only, in natural name order. ``image.cam_from_world()`` is already camera-from-world in
OpenCV axes. K comes from the camera's focal length and principal point, shifted by -0.5 px because COLMAP
puts pixel centres at half-integers; distortion parameters (OPENCV, SIMPLE_RADIAL, ...) go to the meta and the
images are left as they are. COLMAP poses are an SfM estimate, so they are marked as a Sim(3) reference.
"""

from __future__ import annotations

import logging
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
)
from stages.common.geometry import scale_intrinsics
from stages.common.layout import Scene

logger = logging.getLogger(__name__)

NAME = "colmap"
DESCRIPTION = "COLMAP sparse model (cameras/images[.bin|.txt]) in SRC, SRC/sparse or SRC/sparse/0"


def _is_model(d: Path) -> bool:
    return any((d / f"cameras{e}").is_file() and (d / f"images{e}").is_file() for e in (".bin", ".txt"))


def model_dir(src: Path) -> Path | None:
    """The folder holding the model files, or None."""
    for d in (src, src / "sparse" / "0", src / "sparse", src / "colmap" / "sparse" / "0"):
        if d.is_dir() and _is_model(d):
            return d
    return None


def detect(src: Path) -> bool:
    return model_dir(src) is not None


def _image_root(src: Path, model: Path, options: ReaderOptions) -> Path | None:
    if options.image_dir is not None:
        p = Path(options.image_dir)
        return p if p.is_absolute() else src / p
    for d in (src / "images", model.parent / "images", model.parent.parent / "images", src):
        if d.is_dir() and d != model:
            return d
    return None


def read(src: Path, options: ReaderOptions) -> Scene:
    """Read a COLMAP model and the registered images it names."""
    import pycolmap

    model = model_dir(src)
    if model is None:
        raise GTError(f"{src}: no COLMAP model (cameras + images .bin/.txt) in ., sparse/ or sparse/0")
    try:
        rec = pycolmap.Reconstruction(str(model))
    except Exception as exc:  # pycolmap raises plain RuntimeError/ValueError for unreadable models
        raise GTError(f"{model}: pycolmap cannot read the model ({exc})") from exc
    imgs = sorted((im for im in rec.images.values() if im.has_pose), key=lambda im: natural_key(im.name))
    if not imgs:
        raise GTError(f"{model}: no registered image")
    imgs = imgs[: limit(len(imgs), options)]
    root = _image_root(src, model, options)
    if options.load_images and root is None:
        raise GTError(f"{src}: no image folder found; give image_dir")
    paths = [root / im.name if root is not None else Path(im.name) for im in imgs]
    missing = [str(p) for p in paths if options.load_images and not p.is_file()]
    if missing:
        raise GTError(f"{len(missing)} images of the model are missing, e.g. {missing[0]}")
    images = load_images(paths, options)
    ks, cams, dist = [], [], {}
    for i, im in enumerate(imgs):
        cam = rec.cameras[im.camera_id]
        k = np.array(cam.calibration_matrix(), dtype=np.float64)
        k[:2, 2] -= 0.5
        if images is not None:
            iw, ih = images[i].shape[1], images[i].shape[0]
        else:  # cameras only: the image size from the file header, if the file is there
            iw, ih = image_size(paths[i]) if paths[i].is_file() else (cam.width, cam.height)
        if (iw, ih) != (cam.width, cam.height):
            k = scale_intrinsics(k, iw / cam.width, ih / cam.height)
        ks.append(k)
        cams.append(np.asarray(im.cam_from_world().matrix(), dtype=np.float64))
        extra_idx = list(cam.extra_params_idxs())
        params = np.asarray(cam.params, dtype=np.float64)
        if extra_idx and np.any(params[extra_idx]):
            names = [s.strip() for s in cam.params_info.split(",")]
            dist[str(im.camera_id)] = {
                "model": cam.model.name,
                "params": {names[j]: float(params[j]) for j in extra_idx},
            }
    stems = [Path(im.name).stem for im in imgs]
    if len(set(stems)) != len(stems):  # images in sub-folders may share stems
        stems = [str(Path(im.name).with_suffix("")).replace("/", "_") for im in imgs]
    distortion = None
    if dist:
        distortion = {"per_camera": dist, "frame_camera_ids": [int(im.camera_id) for im in imgs]}
    return Scene(
        image_names=[f"{s}.png" for s in stems],
        cam_from_worlds=np.array(cams),
        intrinsics=np.array(ks),
        images=images,
        sources=[im.name for im in imgs],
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
            notes=["principal point shifted by -0.5 px (COLMAP pixel-corner -> pixel-centre convention)"],
            model_dir=str(model.relative_to(src)) if model != src else ".",
            unregistered_images=len(rec.images) - sum(1 for im in rec.images.values() if im.has_pose),
        ),
    )
