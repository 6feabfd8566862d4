"""Initialisers: cameras for a clip from somewhere other than two-view geometry.

An :class:`Initialiser` returns, for the clip's frames, camera-from-world poses (OpenCV axes) and pixel
intrinsics (pixel centres at integers) at ingest's frame size, with a per-frame flag of which frames it knows.
Backends: ``vggt`` (a feed-forward network from local weights, :mod:`stages.sfm.feed_forward`) and
``reference`` (a unified-layout scene, e.g. converted ground truth, optionally perturbed by :class:`InitNoise`
to stand in for a network's errors). The sfm stage decides when one is used.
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
    def initialise(self, clip_source: str, frames: Sequence[Mapping[str, Any]], frames_dir: Path) -> Initialisation:
        """Cameras for ``frames`` (images under ``frames_dir``); raises :class:`InitialiserError` when it has none."""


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

    def __init__(self, root: str | Path, noise: InitNoise | None = None) -> None:
        self.root = Path(root)
        self.noise = noise

    def initialise(self, clip_source: str, frames: Sequence[Mapping[str, Any]], frames_dir: Path) -> Initialisation:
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
        init = Initialisation(poses, ks, idx >= 0, self.name)
        return init if self.noise is None or not self.noise.any() else perturb(init, self.noise)


@dataclass(frozen=True)
class InitNoise:
    """Errors added to an initialiser's cameras: every focal length scaled by ``1 ± focal_pct / 100`` (one
    sign per clip), each rotation turned by ``rotation_deg`` about a random axis, each camera centre moved
    across so that the direction to its neighbour turns by about ``direction_deg``."""

    focal_pct: float = 0.0
    rotation_deg: float = 0.0
    direction_deg: float = 0.0
    seed: int = 0

    def any(self) -> bool:
        return bool(self.focal_pct or self.rotation_deg or self.direction_deg)


def _turn(axis: np.ndarray, deg: float) -> np.ndarray:
    """Rotation matrix of ``deg`` degrees about the unit ``axis`` (Rodrigues)."""
    k = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = np.deg2rad(deg)
    return np.eye(3) + np.sin(a) * k + (1 - np.cos(a)) * k @ k


def perturb(init: Initialisation, noise: InitNoise) -> Initialisation:
    """``init`` with ``noise``'s errors on its known frames (seeded: the same noise every run)."""
    rng = np.random.default_rng(noise.seed)
    poses = init.cam_from_worlds.copy()
    ks = init.intrinsics.copy()
    ks[:, :2, :2] *= 1.0 + rng.choice([-1.0, 1.0]) * noise.focal_pct / 100.0
    known = np.nonzero(init.known)[0]
    centres = np.stack([-p[:, :3].T @ p[:, 3] for p in poses])
    steps = np.linalg.norm(np.diff(centres[known], axis=0), axis=1)
    step = float(np.median(steps)) if len(steps) else 0.0
    for q in known:
        axis = rng.normal(size=3)
        rot = _turn(axis / np.linalg.norm(axis), noise.rotation_deg) @ poses[q, :, :3]
        centre = centres[q] + rng.normal(size=3) / np.sqrt(3) * step * np.tan(np.deg2rad(noise.direction_deg))
        poses[q] = np.concatenate([rot, (-rot @ centre)[:, None]], axis=1)
    return Initialisation(poses, ks, init.known.copy(), f"{init.backend}+noise")


@dataclass(frozen=True)
class InitialiserSettings:
    """What :func:`make_initialiser` needs: the backend, the reference root (and its noise) or the weights,
    the torch device and the frames per forward pass of a network."""

    backend: str
    reference_root: str | None = None
    noise: InitNoise | None = None
    weights: str | None = None
    device: str = "cpu"
    max_frames: int = 24
    pixel_area: int = 518 * 392


def make_initialiser(settings: InitialiserSettings) -> Initialiser | None:
    """The configured initialiser (None for backend "none")."""
    if settings.backend == "none":
        return None
    if settings.backend == "reference":
        if not settings.reference_root:
            raise InitialiserError("sfm.reference_root is not set: the reference initialiser needs a scene root")
        return ReferenceInitialiser(settings.reference_root, settings.noise)
    if settings.backend == "vggt":
        from stages.sfm.feed_forward import FeedForwardInitialiser

        if not settings.weights:
            raise InitialiserError("sfm.initialiser_weights is not set: the vggt initialiser needs local weights")
        return FeedForwardInitialiser(settings.weights, settings.device, settings.max_frames, settings.pixel_area)
    raise InitialiserError(f"sfm.initialiser = {settings.backend!r}: unknown backend (known: none, reference, vggt)")
