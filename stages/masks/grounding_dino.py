"""The ``grounding_dino`` mask backend: open-vocabulary boxes of movable categories, filled as masks.

Grounding DINO (``AutoModelForZeroShotObjectDetection`` + ``AutoProcessor`` of ``transformers``) with
the paper's movable categories as the text prompt ("a person. a car. ..."). Weights from a local
directory only (``local_files_only``); a missing directory is an error naming the setting.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stages.base import StageError

log = logging.getLogger(__name__)

#: Movable categories (people, vehicles, animals: what the paper excludes from matching).
CATEGORIES = (
    "person", "car", "truck", "bus", "bicycle", "motorcycle", "train", "boat",
    "dog", "cat", "horse", "bird", "animal",
)  # fmt: skip


class DetectorUnavailable(StageError):
    """The Grounding DINO weights directory is missing or cannot be loaded."""

    code = "detector_unavailable"


def text_prompt(categories: tuple[str, ...] = CATEGORIES) -> str:
    """Grounding DINO's prompt format: lower-case phrases each ended by a period."""
    return " ".join(f"{c.lower().strip()}." for c in categories)


@dataclass
class GroundingDino:
    model: Any
    processor: Any
    device: str
    box_threshold: float
    text_threshold: float
    prompt: str

    @classmethod
    def load(cls, path: str, *, device: str, box_threshold: float, text_threshold: float) -> GroundingDino:
        if not path or not Path(path).is_dir():
            raise DetectorUnavailable(f"masks.gdino_model must name a local Grounding DINO directory, got {path!r}")
        try:
            from transformers import AutoModelForZeroShotObjectDetection, AutoProcessor

            processor = AutoProcessor.from_pretrained(path, local_files_only=True)
            model = AutoModelForZeroShotObjectDetection.from_pretrained(path, local_files_only=True).to(device).eval()
        except (OSError, ValueError) as exc:
            raise DetectorUnavailable(f"cannot load Grounding DINO from {path}: {exc}") from exc
        return cls(model, processor, device, box_threshold, text_threshold, text_prompt())

    def boxes(self, rgb: np.ndarray) -> np.ndarray:
        """(K, 4) float boxes (x0, y0, x1, y1) in pixels of ``rgb`` (H, W, 3) uint8."""
        import torch

        inputs = self.processor(images=rgb, text=self.prompt, return_tensors="pt").to(self.device)
        with torch.inference_mode():
            outputs = self.model(**inputs)
        res = self.processor.post_process_grounded_object_detection(
            outputs,
            inputs["input_ids"],
            threshold=self.box_threshold,
            text_threshold=self.text_threshold,
            target_sizes=[rgb.shape[:2]],
        )[0]
        return res["boxes"].detach().cpu().numpy().reshape(-1, 4)


def boxes_to_mask(boxes: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(h, w) bool with every box (x0, y0, x1, y1) filled (clipped to the image)."""
    m = np.zeros(shape, bool)
    h, w = shape
    for x0, y0, x1, y1 in np.asarray(boxes).reshape(-1, 4):
        a, b = int(np.clip(np.floor(x0), 0, w)), int(np.clip(np.ceil(x1), 0, w))
        c, d = int(np.clip(np.floor(y0), 0, h)), int(np.clip(np.ceil(y1), 0, h))
        m[c:d, a:b] = True
    return m
