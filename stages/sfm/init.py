"""Initialisation slot: cameras from somewhere other than two-view geometry.

An :class:`Initialiser` returns, for the clip's frames, camera-from-world poses (OpenCV axes) and pixel
intrinsics (OUR convention: pixel centres at integers) at ingest's frame size, with a per-frame flag of which
frames it knows. Used (a) when essential-matrix RANSAC yields too few inliers for an initial pair, or when the
mapper fails (``init = "auto"``), or always (``init = "feed-forward"``); (b) for known intrinsics
(``intrinsics = "reference"``). Backend ``reference`` reads a reference scene in the unified layout.
"""

from __future__ import annotations

import abc
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stages.base import StageError
from stages.common.geometry import scale_intrinsics
from stages.common.layout import LayoutError, is_scene_dir, read_scene
from stages.common.source_match import match_source_keys


class InitialiserError(StageError):
    """The initialiser cannot supply cameras for this clip (no reference scene, no matching frames)."""


@dataclass
class Initialisation:
    """``cam_from_worlds`` (N, 3, 4) camera-from-world, OpenCV axes; ``intrinsics`` (N, 3, 3) pixels at ingest's
    frame size, pixel centres at integers; ``known`` (N,) bool: frames the initialiser has cameras for."""

    cam_from_worlds: np.ndarray
    intrinsics: np.ndarray
    known: np.ndarray
    backend: str


class Initialiser(abc.ABC):
    """Supplies cameras for a clip's frames. ``frames`` are ingest's frames.json entries."""

    name: str

    @abc.abstractmethod
    def initialise(self, clip_source: str, frames: Sequence[Mapping[str, Any]]) -> Initialisation:
        """Cameras for ``frames``; raises :class:`InitialiserError` when it has none."""


def find_reference_scene(root: Path, clip_source: str) -> Path:
    """The scene directory under ``root`` for a clip: ``root`` itself if it is a scene, else a child named after
    the source's file stem, its folder name or its parent folder's name (``.../fountain/images`` -> ``fountain``)."""
    if is_scene_dir(root):
        return root
    src = Path(clip_source)
    for name in (src.stem, src.name, src.parent.name):
        if name and is_scene_dir(root / name):
            return root / name
    raise InitialiserError(
        f"no reference scene for {clip_source!r} under {root} (tried {src.stem!r}, {src.name!r}, {src.parent.name!r})"
    )


class ReferenceInitialiser(Initialiser):
    """Cameras from a unified-layout reference scene (e.g. converted ground truth). Its intrinsics are for the
    source resolution; they are scaled to ingest's frames with c' = (c + 0.5) s - 0.5 (frames.json ``scale``)."""

    name = "reference"

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)

    def initialise(self, clip_source: str, frames: Sequence[Mapping[str, Any]]) -> Initialisation:
        d = find_reference_scene(self.root, clip_source)
        try:
            ref = read_scene(d, load_images=False, load_depths=False)
        except LayoutError as exc:
            raise InitialiserError(str(exc)) from exc
        ref_keys = ref.sources if ref.sources is not None else list(ref.image_names)
        idx = match_source_keys([f["source"] for f in frames], ref_keys)
        if not (idx >= 0).any():
            raise InitialiserError(f"{d}: no reference frame matches the clip's frame sources")
        n = len(frames)
        poses = np.tile(np.eye(4)[:3], (n, 1, 1))
        ks = np.tile(np.eye(3), (n, 1, 1))
        for q, r in enumerate(idx):
            if r < 0:
                continue
            f = frames[q]
            sx = f["width"] / f["source_width"] if f.get("source_width") else f.get("scale", 1.0)
            sy = f["height"] / f["source_height"] if f.get("source_height") else f.get("scale", 1.0)
            poses[q] = ref.cam_from_worlds[r]
            ks[q] = scale_intrinsics(ref.intrinsics[r], sx, sy)
        return Initialisation(poses, ks, idx >= 0, self.name)


def make_initialiser(backend: str, reference_root: str | None) -> Initialiser | None:
    """The configured initialiser (None for backend "none")."""
    if backend == "none":
        return None
    if backend == "reference":
        if not reference_root:
            raise InitialiserError("sfm.reference_root is not set: the reference initialiser needs a scene root")
        return ReferenceInitialiser(reference_root)
    raise InitialiserError(f"sfm.initialiser = {backend!r}: unknown backend (known: none, reference)")
