"""Controlled corruptions of a reconstruction, to build labelled corpora from exact (synthetic) ground
truth: pose noise and jitter, camera roll, scale drift along the path, depth noise and holes.

Poses are camera-from-world (N, 3, 4), OpenCV axes; depths (N, H, W) z-depth, 0 = invalid. Every
function returns new arrays and draws from the given generator only.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from classifiers.geometry import camera_centers

__all__ = ["BAD_LEVELS", "Perturbation", "apply_perturbation", "perturb_depths", "perturb_poses", "random_perturbation"]


@dataclass(frozen=True)
class Perturbation:
    """Magnitudes of each corruption (0 = none)."""

    rot_noise_deg: float = 0.0  #: per-frame random rotation, std of each axis-angle component, degrees
    trans_noise: float = 0.0  #: per-frame centre noise, std as a multiple of the mean step length
    roll_deg: float = 0.0  #: per-frame roll about the optical axis, uniform in +-roll_deg
    scale_drift: float = 0.0  #: the path is stretched by 1 + scale_drift * i / (N - 1) about frame 0
    depth_noise: float = 0.0  #: per-pixel multiplicative log-normal depth noise, std
    depth_frame_scale: float = 0.0  #: per-frame multiplicative log-normal depth scale error, std
    depth_holes: float = 0.0  #: share of depth pixels set invalid (in blocks)


def _rot(rvec: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(rvec, dtype=np.float64).reshape(3, 1))[0]


def perturb_poses(poses: np.ndarray, p: Perturbation, rng: np.random.Generator) -> np.ndarray:
    """Corrupted copy of ``poses`` (N, 3, 4): rotation noise and roll act in the camera frame, noise and
    drift on the camera centres."""
    poses = np.asarray(poses, dtype=np.float64)
    n = len(poses)
    c = camera_centers(poses)
    steps = np.linalg.norm(np.diff(c, axis=0), axis=1)
    step = float(steps.mean()) if len(steps) and steps.mean() > 0 else 1.0
    frac = np.arange(n) / max(1, n - 1)
    c = c[0] + (c - c[0]) * (1.0 + p.scale_drift * frac)[:, None]
    c = c + rng.normal(0.0, p.trans_noise * step, size=c.shape)
    out = np.empty_like(poses)
    for i in range(n):
        d = _rot(np.radians(rng.normal(0.0, p.rot_noise_deg, 3)))
        roll = _rot([0.0, 0.0, np.radians(rng.uniform(-p.roll_deg, p.roll_deg))])
        r = roll @ d @ poses[i, :3, :3]
        out[i, :3, :3] = r
        out[i, :3, 3] = -r @ c[i]
    return out


def perturb_depths(depths: np.ndarray, p: Perturbation, rng: np.random.Generator) -> np.ndarray:
    """Corrupted copy of ``depths`` (N, H, W): log-normal noise per pixel and per frame, block holes."""
    d = np.asarray(depths, dtype=np.float64).copy()
    n, h, w = d.shape
    d *= np.exp(rng.normal(0.0, p.depth_noise, d.shape))
    d *= np.exp(rng.normal(0.0, p.depth_frame_scale, (n, 1, 1)))
    if p.depth_holes > 0:
        block = 8
        gh, gw = -(-h // block), -(-w // block)
        holes = rng.random((n, gh, gw)) < p.depth_holes
        d[np.repeat(np.repeat(holes, block, 1), block, 2)[:, :h, :w]] = 0.0
    return d.astype(np.float32)


def apply_perturbation(
    poses: np.ndarray, depths: np.ndarray | None, p: Perturbation, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray | None]:
    """(poses, depths) corrupted by ``p``; depths None stays None."""
    return perturb_poses(poses, p, rng), None if depths is None else perturb_depths(depths, p, rng)


#: Perturbation field -> magnitude at which a clip counts as bad (severity 1).
BAD_LEVELS: dict[str, float] = {
    "rot_noise_deg": 1.0,
    "trans_noise": 0.3,
    "roll_deg": 8.0,
    "scale_drift": 0.6,
    "depth_noise": 0.06,
    "depth_frame_scale": 0.05,
    "depth_holes": 0.6,
}


def random_perturbation(
    rng: np.random.Generator, max_severity: float = 2.0, guard: tuple[float, float] | None = None
) -> tuple[Perturbation, float]:
    """One or two corruptions with severities (magnitude / :data:`BAD_LEVELS`) uniform in
    [0, ``max_severity``], redrawn while inside the ``guard`` band (lo, hi) of ambiguous clips; returns
    the perturbation and its largest severity (label: good iff < 1)."""
    kinds = rng.choice(list(BAD_LEVELS), size=int(rng.integers(1, 3)), replace=False)
    while True:
        sev = {str(k): float(rng.uniform(0.0, max_severity)) for k in kinds}
        top = max(sev.values())
        if guard is None or not guard[0] <= top <= guard[1]:
            break
    return Perturbation(**{k: s * BAD_LEVELS[k] for k, s in sev.items()}), top
