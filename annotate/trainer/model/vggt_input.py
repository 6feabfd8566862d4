"""The original VGGT's input preprocessing, and mapping its cameras back to the frames' own pixel grid.

``mode="crop"`` (upstream's default): width ``target`` (518), height rounded to a multiple of 14 at the same
aspect, then centre-cropped to ``target`` if taller. ``mode="pad"``: the longer side ``target``, the other
rounded to a multiple of 14, padded with white to ``target x target``. Values in [0, 1]; the normalisation
happens inside the model. Coordinates are continuous pixels with pixel centres at +0.5, in which a resize
by ``s`` and a crop at ``(x0, y0)`` map ``u -> s·u - x0`` exactly.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
import torch


@dataclass(frozen=True)
class FrameToModel:
    """``u_model = sx·u_frame - x0``, ``v_model = sy·v_frame - y0`` (pixel centres at +0.5 on both grids)."""

    sx: float
    sy: float
    x0: float
    y0: float
    model_hw: tuple[int, int]
    """Model input height and width."""
    frame_hw: tuple[int, int]
    """Source frame height and width."""

    def to_model(self, uv: np.ndarray) -> np.ndarray:
        """Frame pixels ``[..., 2]`` (centres at +0.5) -> model-input pixels."""
        return np.stack([self.sx * uv[..., 0] - self.x0, self.sy * uv[..., 1] - self.y0], axis=-1)

    def intrinsics_to_frame(self, k_model: np.ndarray) -> np.ndarray:
        """Model-grid intrinsics ``[..., 3, 3]`` (centres at +0.5) -> the frame's grid, centres at integer
        coordinates (the pipeline's convention)."""
        k = np.array(k_model, dtype=np.float64, copy=True)
        k[..., 0, 2] += self.x0
        k[..., 1, 2] += self.y0
        k[..., 0, :] /= self.sx
        k[..., 1, :] /= self.sy
        k[..., 0, 2] -= 0.5
        k[..., 1, 2] -= 0.5
        return k

    def intrinsics_to_model(self, k_frame: np.ndarray) -> np.ndarray:
        """Frame intrinsics (centres at integer coordinates) -> the model grid (centres at +0.5)."""
        k = np.array(k_frame, dtype=np.float64, copy=True)
        k[..., 0, 2] += 0.5
        k[..., 1, 2] += 0.5
        k[..., 0, :] *= self.sx
        k[..., 1, :] *= self.sy
        k[..., 0, 2] -= self.x0
        k[..., 1, 2] -= self.y0
        return k


def plan(frame_hw: tuple[int, int], mode: Literal["crop", "pad"] = "crop", target: int = 518, patch: int = 14):
    """The resize and crop (or pad) that upstream applies to an ``H x W`` frame, as a ``FrameToModel``."""
    h, w = frame_hw
    if mode == "crop":
        new_w = target
        new_h = round(h * (new_w / w) / patch) * patch
        y0 = (new_h - target) / 2 if new_h > target else 0.0
        out_h = min(new_h, target)
        return FrameToModel(new_w / w, new_h / h, 0.0, float(int(y0)), (out_h, new_w), (h, w))
    if mode == "pad":
        if w >= h:
            new_w, new_h = target, round(h * (target / w) / patch) * patch
        else:
            new_h, new_w = target, round(w * (target / h) / patch) * patch
        x0 = -float((target - new_w) // 2)
        y0 = -float((target - new_h) // 2)
        return FrameToModel(new_w / w, new_h / h, x0, y0, (target, target), (h, w))
    raise ValueError(f"unknown preprocessing mode {mode!r}; choose crop or pad")


def preprocess(
    frames: Sequence[np.ndarray], mode: Literal["crop", "pad"] = "crop", target: int = 518
) -> tuple[torch.Tensor, FrameToModel]:
    """RGB uint8 frames of one size -> ``[S, 3, H, W]`` float in [0, 1] and the frame-to-model map."""
    sizes = {f.shape[:2] for f in frames}
    if len(sizes) != 1:
        raise ValueError(f"frames of one clip must share a size, got {sorted(sizes)}")
    geo = plan(frames[0].shape[:2], mode, target)
    h, w = geo.frame_hw
    rh, rw = round(h * geo.sy), round(w * geo.sx)
    out = []
    for f in frames:
        img = cv2.resize(f, (rw, rh), interpolation=cv2.INTER_CUBIC)
        if geo.x0 < 0 or geo.y0 < 0:  # pad with white
            canvas = np.full((*geo.model_hw, 3), 255, dtype=np.uint8)
            canvas[int(-geo.y0) : int(-geo.y0) + rh, int(-geo.x0) : int(-geo.x0) + rw] = img
            img = canvas
        else:
            img = img[int(geo.y0) : int(geo.y0) + geo.model_hw[0], int(geo.x0) : int(geo.x0) + geo.model_hw[1]]
        out.append(img)
    return torch.from_numpy(np.stack(out)).permute(0, 3, 1, 2).float() / 255.0, geo
