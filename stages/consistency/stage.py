"""The ``consistency`` stage: keep only depth that other frames confirm (:mod:`stages.consistency.check`).

Artifacts::

    scene/      the mvs scene with masks/ (255 = valid depth) and depths zeroed where invalid
    counts.npz  per frame (key = image stem) the number of agreeing neighbours, uint8 (H, W)

Movable-object pixels (the ``masks`` stage, when in the run; else the scene's ``dynamic_masks``) are never
valid. A clip whose valid-pixel fraction is below ``min_valid_fraction`` is rejected (the paper's 5 %).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from stages.base import ClipInput, Resources, Stage, StageConfig, StageContext, StageError, StageResult
from stages.common.layout import read_scene, write_scene
from stages.common.movers import has_movers
from stages.consistency.check import ConsistencyOptions, consistency_masks, neighbours_by_distance
from stages.consistency.schema import CONSISTENCY
from stages.mvs.stage import load_masks
from stages.registry import register

log = logging.getLogger(__name__)


class ConsistencyInputError(StageError):
    """The mvs scene has no depth maps."""

    code = "missing_upstream"


@dataclass(frozen=True)
class Config(StageConfig):
    """Agreement thresholds and the clip-level yield threshold."""

    rel_depth_tol: float = 0.01  #: largest relative depth difference between a frame and a neighbour
    reproj_tol: float = 2.0  #: largest forward-backward reprojection distance, pixels
    min_agree: int = 2  #: neighbours that must agree (capped at the neighbours a frame has; 2 frames -> 1)
    num_neighbours: int = 8  #: neighbours per frame, nearest camera centres first (0 = all frames)
    #: min_agree for clips with movers (masks stage, or a Dynamic pre-filter verdict): missed movers can look
    #: static over a few nearby frames
    min_agree_with_movers: int = 4
    movers_min_masked: float = 0.005  #: a clip has movers when the masks stage masked this share of its pixels
    min_valid_fraction: float = 0.05  #: share of valid pixels under which a clip is rejected (the paper's 5 %)

    def __post_init__(self) -> None:
        if self.rel_depth_tol <= 0 or self.reproj_tol <= 0 or self.min_agree < 1 or self.min_agree_with_movers < 1:
            raise ValueError("consistency: tolerances must be > 0 and min_agree >= 1")
        if not 0 <= self.min_valid_fraction <= 1:
            raise ValueError("consistency: min_valid_fraction must be in [0, 1]")

    def options(self) -> ConsistencyOptions:
        return ConsistencyOptions(self.rel_depth_tol, self.reproj_tol, self.min_agree, self.num_neighbours)


#: What each rejection code means.
REASON_CODES = {"consistency.valid_fraction": "fewer pixels with consistent depth than min_valid_fraction"}


@register
class ConsistencyStage(Stage):
    name = "consistency"
    version = 3
    requires = ("mvs",)
    optional = ("masks",)
    Config = Config
    resources = Resources(cpus=1, memory_mb=4096)
    schema = CONSISTENCY
    reason_codes = REASON_CODES

    def process(self, clip: ClipInput, upstream: Mapping[str, Mapping[str, Any]], ctx: StageContext) -> StageResult:
        cfg: Config = self.config  # type: ignore[assignment]
        scene = read_scene(ctx.upstream_dir("mvs") / "scene")
        if scene.depths is None:
            raise ConsistencyInputError(f"{ctx.upstream_dir('mvs') / 'scene'} has no depths/")
        excluded = scene.dynamic_masks
        if "masks" in ctx.upstream_dirs:
            excluded = load_masks(ctx.upstream_dirs["masks"] / "masks", scene)
        opts = cfg.options()
        movers = has_movers(upstream, cfg.movers_min_masked)
        if movers:
            # Movers the masks missed (e.g. walking along the camera's path) can look static over a few
            # nearby frames; where movers were seen at all, demand agreement from more frames.
            opts = dataclasses.replace(opts, min_agree=max(opts.min_agree, cfg.min_agree_with_movers))
        neighbours = neighbours_by_distance(scene.cam_from_worlds, opts.num_neighbours)
        valid, counts = consistency_masks(
            scene.depths, scene.intrinsics, scene.cam_from_worlds, opts, excluded=excluded, neighbours=neighbours
        )
        per_frame = valid.reshape(len(scene), -1).mean(1)
        frac = float(valid.mean())
        columns: dict[str, Any] = {
            "n_frames": len(scene),
            "valid_fraction": frac,
            "frame_valid_min": float(per_frame.min()),
            "frame_valid_median": float(np.median(per_frame)),
            "frame_valid_max": float(per_frame.max()),
            "depth_fraction": float((scene.depths > 0).mean()),
            "min_agree": min(opts.min_agree, min(len(n) for n in neighbours)),
            "mean_neighbours": float(np.mean([len(n) for n in neighbours])),
            "movers": movers,
        }
        depths = np.where(valid, scene.depths, 0).astype(np.float32)
        write_scene(ctx.artifact_dir / "scene", replace(scene, depths=depths, masks=valid))
        np.savez_compressed(
            ctx.artifact_dir / "counts.npz",
            **{
                Path(n).stem: np.minimum(c, 255).astype(np.uint8)
                for n, c in zip(scene.image_names, counts, strict=True)
            },
        )
        log.info("%s: %.1f%% of pixels consistent", clip.clip_id, 100 * frac)
        if frac < cfg.min_valid_fraction:
            return StageResult.rejected(
                f"{100 * frac:.2f}% of pixels have consistent depth; at least {100 * cfg.min_valid_fraction:g}% needed",
                reason_code="consistency.valid_fraction",
                **columns,
            )
        return StageResult(columns=columns)
