"""The ``transformers`` prefilter backend: a local VLM directory (Qwen2-VL / Qwen2.5-VL / LLaVA-style
models that load with ``AutoModelForImageTextToText`` + ``AutoProcessor``), the paper's prompt verbatim
and the same answer validation as the endpoint backend.

Weights are read from ``Config.model`` (a directory) with ``local_files_only``; nothing is downloaded.
The frames go in as images of one user turn (prompt text first), through the processor's chat template;
generation is greedy unless ``temperature`` > 0.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stages.base import StageError
from stages.prefilter.prompt import PROMPT, Verdict, parse_answer

log = logging.getLogger(__name__)


class ModelUnavailable(StageError):
    """The VLM directory is missing or cannot be loaded."""

    code = "model_unavailable"


def _shrink(rgb: np.ndarray, max_side: int) -> np.ndarray:
    s = max_side / max(rgb.shape[:2])
    if s >= 1:
        return rgb
    return cv2.resize(rgb, (round(rgb.shape[1] * s), round(rgb.shape[0] * s)), interpolation=cv2.INTER_AREA)


@dataclass
class TransformersBackend:
    model: Any
    processor: Any
    device: str
    max_tokens: int
    temperature: float
    image_side: int

    @classmethod
    def from_config(cls, cfg: Any) -> TransformersBackend:
        path = cfg.model
        if not path or not Path(path).is_dir():
            raise ModelUnavailable(
                f"prefilter.model must name a local VLM directory for the transformers backend, got {path!r}"
            )
        try:
            from transformers import AutoModelForImageTextToText, AutoProcessor

            processor = AutoProcessor.from_pretrained(path, local_files_only=True)
            model = AutoModelForImageTextToText.from_pretrained(path, local_files_only=True).to(cfg.device).eval()
        except (OSError, ValueError, KeyError) as exc:
            raise ModelUnavailable(f"cannot load a VLM from {path}: {exc}") from exc
        return cls(model, processor, cfg.device, cfg.max_tokens, cfg.temperature, cfg.image_side)

    def inputs(self, images: list[np.ndarray]) -> Any:
        """Processor outputs (token ids, pixel values, ...) for the prompt and ``images`` (RGB uint8)."""
        from PIL import Image

        pil = [Image.fromarray(_shrink(im, self.image_side)) for im in images]
        content = [{"type": "text", "text": PROMPT}] + [{"type": "image"} for _ in pil]
        messages = [{"role": "user", "content": content}]
        text = self.processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False)
        return self.processor(text=[text], images=pil, return_tensors="pt").to(self.device)

    def classify(self, images: list[np.ndarray]) -> tuple[Verdict, dict[str, Any]]:
        """Verdict for the clip shown by ``images``; raises InvalidAnswer (raw text kept) on a bad reply."""
        import torch

        inputs = self.inputs(images)
        kw: dict[str, Any] = {"max_new_tokens": self.max_tokens, "do_sample": self.temperature > 0}
        if self.temperature > 0:
            kw["temperature"] = self.temperature
        with torch.inference_mode():
            out = self.model.generate(**inputs, **kw)
        new = out[:, inputs["input_ids"].shape[1] :]
        raw = self.processor.batch_decode(new, skip_special_tokens=True)[0]
        log.debug("VLM answer: %r", raw[:500])
        return parse_answer(raw), {"attempts": 1}
