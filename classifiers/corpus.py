"""Labelled feature tables from exact reconstructions: each base clip (ground-truth cameras and
depths) is corrupted by :func:`~classifiers.perturb.random_perturbation` many times; a corrupted copy
is good when its largest severity is below 1 and its base is good (e.g. a rotation-only clip is bad
however clean its cameras).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from classifiers.features import FEATURE_SCHEMA, compute_features
from classifiers.perturb import apply_perturbation, random_perturbation

__all__ = ["BaseClip", "Corpus", "build_corpus"]


@dataclass(frozen=True)
class BaseClip:
    """An exact reconstruction: camera-from-world (N, 3, 4) OpenCV, intrinsics (N, 3, 3) pixels, z-depths
    (N, H, W) or None; ``masks`` valid pixels or None; ``good`` whether an uncorrupted copy is a good label; ``kind`` static / dynamic."""

    name: str
    cam_from_worlds: np.ndarray
    intrinsics: np.ndarray
    depths: np.ndarray | None
    masks: np.ndarray | None = None  #: (N, H, W) bool valid pixels (e.g. static pixels of a dynamic clip)
    good: bool = True
    kind: str = "static"


@dataclass
class Corpus:
    """``x`` (n, F) in FEATURE_SCHEMA order, ``y`` (n,) {0, 1}, ``kinds`` (n,) str, ``names`` (n,) str,
    ``severity`` (n,) largest corruption severity, ``features`` the per-clip dicts."""

    x: np.ndarray
    y: np.ndarray
    kinds: np.ndarray
    names: list[str]
    severity: np.ndarray
    features: list[dict[str, float]]

    def table(self, kind: str) -> tuple[np.ndarray, np.ndarray]:
        m = self.kinds == kind
        return self.x[m], self.y[m]


def build_corpus(
    bases: Sequence[BaseClip],
    n: int,
    seed: int = 0,
    max_severity: float = 2.0,
    guard: tuple[float, float] | None = (0.7, 1.4),
) -> Corpus:
    """``n`` corrupted clips, cycling through ``bases``; deterministic for a given ``seed``. Severities
    in the ``guard`` band (clips a person could not call either way) are not drawn; None keeps them."""
    rng = np.random.default_rng(seed)
    feats, ys, kinds, names, sevs = [], [], [], [], []
    for i in range(n):
        base = bases[i % len(bases)]
        pert, sev = random_perturbation(rng, max_severity, guard)
        poses, depths = apply_perturbation(base.cam_from_worlds, base.depths, pert, rng)
        feats.append(compute_features(poses, base.intrinsics, depths=depths, masks=base.masks))
        ys.append(int(base.good and sev < 1.0))
        kinds.append(base.kind)
        names.append(f"{base.name}-{i:04d}")
        sevs.append(sev)
    x = np.stack([FEATURE_SCHEMA.vector(f) for f in feats])
    return Corpus(x, np.array(ys), np.array(kinds), names, np.array(sevs), feats)
