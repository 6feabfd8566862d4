"""The vggt-omega unified layout itself: read, validate, copy (optionally the first N frames)."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from annotate.gt.base import GTError, ReaderOptions, limit
from stages.common.layout import LayoutError, Scene, is_scene_dir, read_scene

NAME = "unified"
DESCRIPTION = "vggt-omega unified layout (images/, depths/, cam_from_worlds.npy, intrinsics.npy, ...)"


def detect(src: Path) -> bool:
    return is_scene_dir(src)


def read(src: Path, options: ReaderOptions) -> Scene:
    """Read and validate a scene directory; rotations must be orthonormal and intrinsics finite."""
    try:
        scene = read_scene(src, load_images=options.load_images, load_depths=options.load_images)
    except LayoutError as exc:
        raise GTError(str(exc)) from exc
    r = scene.cam_from_worlds[:, :, :3]
    if not np.all(np.isfinite(scene.cam_from_worlds)) or not np.all(np.isfinite(scene.intrinsics)):
        raise GTError(f"{src}: non-finite cameras or intrinsics")
    if len(r) and np.abs(np.swapaxes(r, 1, 2) @ r - np.eye(3)).max() > 1e-3:
        raise GTError(f"{src}: cam_from_worlds rotations are not orthonormal")
    n = limit(len(scene), options)

    def head(x: object) -> object:
        return None if x is None else x[:n]

    extra = dict(scene.extra)
    extra.setdefault("gt_format", NAME)
    extra.setdefault("source_dir", str(src.resolve()))
    return dataclasses.replace(
        scene,
        image_names=scene.image_names[:n],
        cam_from_worlds=scene.cam_from_worlds[:n],
        intrinsics=scene.intrinsics[:n],
        images=head(scene.images),
        depths=head(scene.depths),
        masks=head(scene.masks),
        dynamic_masks=head(scene.dynamic_masks),
        sources=head(scene.sources),
        image_sizes=head(scene.image_sizes),
        ranking=None if scene.ranking is None else scene.ranking[:n, :n],
        extra=extra,
    )
