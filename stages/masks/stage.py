"""The ``masks`` stage: per-frame masks of movable or moving things (the paper's dynamic masks).

Artifacts: ``masks/NNNNN.png`` (uint8, 255 = movable / moving; one per ingest frame, same name and size).
Backends (``Config.backend``): ``motion`` (default, CPU: flow vs camera geometry + HOG people,
:mod:`.motion`; HOG people only on a photo collection, whose frames differ in size), ``grounding_dino`` (open-vocabulary boxes, :mod:`.grounding_dino`), ``gt`` (ground-truth
masks from ``gt_root``, :mod:`.gt_backend`). With ``prefilter`` in the run, its rejection stops the clip.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import cv2
import numpy as np

from stages.base import ClipInput, Resources, Stage, StageConfig, StageContext, StageError, StageResult
from stages.masks import cleanup
from stages.masks.schema import MASKS
from stages.prefilter.frames import read_all, to_gray
from stages.registry import register

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config(StageConfig):
    """Backend and its settings; pixel sizes are at ``work_side`` unless noted."""

    backend: Literal["motion", "grounding_dino", "gt"] = "motion"  #: which backend makes the masks
    work_side: int = 320  #: longest side the motion backend works at, pixels (masks are upsampled)
    residual_px: float = 1.0  #: flow residual (pixels) above which a pixel moves ...
    residual_rel: float = 0.05  #: ... plus this fraction of the pair's median flow
    target_flow_px: float = 12.0  #: frame gap chosen so the background moves about this much (pixels) ...
    max_gap: int = 4  #: ... but at most this many ingest frames (a still camera uses it)
    focal_frac: float = 0.8  #: guessed focal length / longest side for the essential-matrix fit
    open_px: int = 1  #: opening radius (drops specks), pixels
    close_px: int = 2  #: closing radius (fills holes), pixels
    min_area_frac: float = 0.001  #: components smaller than this share of the image are dropped
    temporal_px: int = 6  #: a pixel needs a neighbour frame's mask within this reach (0: off)
    dilate_px: int = 2  #: final dilation, pixels
    hog_people: bool = True  #: add OpenCV HOG people boxes (movable, moving or not)
    hog_min_weight: float = 1.0  #: HOG SVM score of a kept person box
    gdino_model: str = ""  #: local Grounding DINO directory (transformers format)
    gdino_box_threshold: float = 0.3  #: Grounding DINO box score threshold
    gdino_text_threshold: float = 0.25  #: Grounding DINO text score threshold
    device: str = "cpu"  #: torch device of grounding_dino
    gt_root: str = ""  #: gt backend: root holding <clip name>/dynamic_masks/ and sources.json

    def __post_init__(self) -> None:
        if self.work_side < 32 or min(self.open_px, self.close_px, self.dilate_px, self.temporal_px) < 0:
            raise ValueError("masks: work_side >= 32 and pixel radii >= 0")


class MaskError(StageError):
    """A mask could not be written."""


@register
class MasksStage(Stage):
    name = "masks"
    version = 1
    requires = ("ingest",)
    optional = ("prefilter",)
    Config = Config
    resources = Resources(cpus=1, memory_mb=2048)
    schema = MASKS

    def __init__(self, config: StageConfig | None = None) -> None:
        super().__init__(config)
        self._gdino: Any = None

    def setup(self) -> None:
        cfg = self.config
        if cfg.backend == "grounding_dino" and self._gdino is None:
            from stages.masks.grounding_dino import GroundingDino

            self._gdino = GroundingDino.load(
                cfg.gdino_model,
                device=cfg.device,
                box_threshold=cfg.gdino_box_threshold,
                text_threshold=cfg.gdino_text_threshold,
            )

    def __setstate__(self, state: dict[str, Any]) -> None:
        super().__setstate__(state)
        self._gdino = None

    def process(self, clip: ClipInput, upstream: Mapping[str, Mapping[str, Any]], ctx: StageContext) -> StageResult:
        cfg = self.config
        entries, frames = read_all(ctx.upstream_dir("ingest"))
        n_boxes = 0
        if cfg.backend == "gt":
            from stages.masks.gt_backend import gt_masks

            masks = gt_masks(cfg.gt_root, clip.source, entries)
        elif cfg.backend == "grounding_dino":
            from stages.masks.grounding_dino import boxes_to_mask

            self.setup()
            masks = []
            for f in frames:
                b = self._gdino.boxes(f)
                n_boxes += len(b)
                masks.append(boxes_to_mask(b, f.shape[:2]))
        else:
            masks, n_boxes = self._motion(frames)
        out = ctx.artifact_dir / "masks"
        out.mkdir()
        fractions = []
        for e, m in zip(entries, masks, strict=True):
            if not cv2.imwrite(str(out / e["name"]), m.astype(np.uint8) * 255):
                raise MaskError(f"could not write mask {e['name']}")
            fractions.append(float(m.mean()))
        return StageResult(
            columns={
                "backend": cfg.backend,
                "n_frames": len(masks),
                "masked_fraction": float(np.mean(fractions)) if fractions else 0.0,
                "masked_fraction_max": float(np.max(fractions)) if fractions else 0.0,
                "n_people_boxes": n_boxes,
            }
        )

    def _motion(self, frames: list[np.ndarray]) -> tuple[list[np.ndarray], int]:
        """Motion masks and HOG people boxes. Frames of several sizes are a photo collection: nothing moves
        from one photo to the next in a way flow can follow, so only the people boxes are masked."""
        from stages.masks.motion import people_boxes, raw_masks

        cfg = self.config
        gray = [to_gray(f, cfg.work_side) for f in frames]
        n_sizes = len({g.shape for g in gray})
        if n_sizes > 1:
            log.info("frames of %d sizes (a photo collection): people boxes only, no motion masks", n_sizes)
            small = [np.zeros(g.shape, bool) for g in gray]
        else:
            raw = raw_masks(
                gray,
                residual_px=cfg.residual_px,
                residual_rel=cfg.residual_rel,
                target_px=cfg.target_flow_px,
                max_gap=cfg.max_gap,
                focal_frac=cfg.focal_frac,
            )
            small = [
                cleanup.clean(m, open_px=cfg.open_px, min_area_frac=cfg.min_area_frac, close_px=cfg.close_px)
                for m in raw
            ]
            small = cleanup.temporal(small, support_px=cfg.temporal_px)
        out, n_boxes = [], 0
        for f, m in zip(frames, small, strict=True):
            h, w = f.shape[:2]
            full = cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
            s = w / m.shape[1]
            full = cleanup.dilate(full, round(cfg.dilate_px * s))
            if cfg.hog_people:
                for x, y, bw, bh in people_boxes(f, min_weight=cfg.hog_min_weight):
                    full[max(y, 0) : y + bh, max(x, 0) : x + bw] = True
                    n_boxes += 1
            out.append(full)
        return out, n_boxes
