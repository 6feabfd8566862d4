"""The ``vggt`` initialiser: cameras from a feed-forward network (VGGT-1B, a released VGGT-Ω, or a checkpoint of
``annotate train``) on local weights.

At most ``max_frames`` frames go through one forward pass: evenly spaced over the clip, first and last
included. The others are left unknown; the sfm stage registers them against the model triangulated from the
known ones. Weights are loaded once per process and device.
"""

from __future__ import annotations

import functools
import logging
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stages.sfm.init import Initialisation, Initialiser, InitialiserError

log = logging.getLogger(__name__)


@functools.lru_cache(maxsize=2)
def _predictor(weights: str, device: str, pixel_area: int):
    from annotate.trainer.camera_predictor import load_camera_predictor
    from annotate.trainer.model.checkpoint import CheckpointError

    try:
        return load_camera_predictor(weights, device, pixel_area)
    except (CheckpointError, OSError) as exc:
        raise InitialiserError(f"sfm.initialiser_weights = {weights!r}: {exc}") from exc


def spread(n: int, k: int) -> list[int]:
    """``min(n, k)`` indices evenly spaced over ``range(n)``, first and last included."""
    if k >= n:
        return list(range(n))
    if k < 2:
        raise ValueError("a forward pass needs at least 2 frames")
    return sorted({round(i * (n - 1) / (k - 1)) for i in range(k)})


class FeedForwardInitialiser(Initialiser):
    """Cameras predicted by a network from the frames themselves."""

    name = "vggt"

    def __init__(
        self, weights: str | Path, device: str = "cpu", max_frames: int = 24, pixel_area: int = 518 * 392
    ) -> None:
        self.weights = str(weights)
        self.device = device
        self.max_frames = max_frames
        self.pixel_area = pixel_area

    def initialise(self, clip_source: str, frames: Sequence[Mapping[str, Any]], frames_dir: Path) -> Initialisation:
        predictor = _predictor(self.weights, self.device, self.pixel_area)
        n = len(frames)
        take = spread(n, self.max_frames)
        images = []
        for q in take:
            bgr = cv2.imread(str(frames_dir / frames[q]["name"]), cv2.IMREAD_COLOR)
            if bgr is None:
                raise InitialiserError(f"cannot read frame {frames_dir / frames[q]['name']}")
            images.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        if len({im.shape for im in images}) != 1:
            raise InitialiserError("the vggt initialiser takes frames of one size (a video), not a photo collection")
        t = time.perf_counter()
        pred = predictor.predict(images)
        log.info(
            "%s: %s predicted %d frames in %.1f s on %s",
            clip_source,
            predictor.kind,
            len(take),
            time.perf_counter() - t,
            predictor.device,
        )
        poses = np.tile(np.eye(4)[:3], (n, 1, 1))
        ks = np.tile(np.eye(3), (n, 1, 1))
        known = np.zeros(n, dtype=bool)
        poses[take], ks[take], known[take] = pred.cam_from_worlds, pred.intrinsics, True
        if not np.isfinite(poses).all() or not np.isfinite(ks).all() or (ks[known, 0, 0] <= 0).any():
            raise InitialiserError("the network predicted non-finite cameras or a non-positive focal length")
        return Initialisation(poses, ks, known, f"{self.name}:{predictor.kind}")
