"""Feed-forward cameras for a clip's frames from local weights: the original VGGT (VGGT-1B ``model.pt``) or a
VGGT-Ω (a released checkpoint, or a run or checkpoint of ``annotate train``); the kind is read from the keys.

Output: camera-from-world ``[S, 3, 4]`` (OpenCV axes, the first frame's camera at the identity, lengths in the
model's units) and pixel intrinsics ``[S, 3, 3]`` in the frames' own pixel grid with pixel centres at integer
coordinates (the pipeline's convention): the model's resize and crop are undone exactly.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Literal

import cv2
import numpy as np
import torch

from annotate.trainer.model import pose_encoding
from annotate.trainer.model.checkpoint import CheckpointError, read_state_dict, strict_load
from annotate.trainer.model.vggt import VGGT, VGGTConfig
from annotate.trainer.model.vggt_input import preprocess

log = logging.getLogger(__name__)

Kind = Literal["vggt", "vggt-omega"]


def weights_kind(keys: Sequence[str]) -> Kind:
    """``vggt`` for VGGT-1B's layout (its camera head's ``empty_pose_tokens``), ``vggt-omega`` for VGGT-Ω's
    (a ``camera_head.token_norm``, released or pre-release names)."""
    names = set(keys)
    if "camera_head.empty_pose_tokens" in names:
        return "vggt"
    if any(k.startswith("aggregator.") for k in names) and any("camera_head" in k for k in names):
        return "vggt-omega"
    raise CheckpointError("the weights are neither VGGT's nor VGGT-Ω's (no aggregator and camera head keys)")


def weights_file(path: Path) -> Path:
    """A run folder (newest checkpoint), a checkpoint folder or a weights file -> the weights file."""
    if path.is_dir() and (path / "checkpoints").is_dir():
        done = sorted((path / "checkpoints").glob("step-*"), key=lambda p: int(p.name.split("-")[1]))
        if not done:
            raise CheckpointError(f"{path} is a training run without checkpoints")
        path = done[-1]
    if path.is_dir():
        path = path / "model.safetensors"
    if not path.is_file():
        raise CheckpointError(f"no weights at {path}")
    return path


def vggt_config_beside(weights: Path) -> VGGTConfig:
    """VGGT sizes from a ``config.json`` beside the weights (VGGTConfig's field names, or the parity fixtures'
    ``constructor`` form); VGGT-1B's without one."""
    cfg_path = weights.parent / "config.json"
    if not cfg_path.is_file():
        return VGGTConfig()
    raw = json.loads(cfg_path.read_text())
    if "constructor" in raw:
        from annotate.trainer.model.parity import vggt_config

        return vggt_config(weights.parent)
    known = {f.name for f in fields(VGGTConfig)}
    values = {k: tuple(v) if isinstance(v, list) else v for k, v in raw.items() if k in known}
    return VGGTConfig(**values)


@dataclass
class PredictedCameras:
    """``cam_from_worlds`` ``[S, 3, 4]``, ``intrinsics`` ``[S, 3, 3]`` (frame grid, centres at integers)."""

    cam_from_worlds: np.ndarray
    intrinsics: np.ndarray


class CameraPredictor:
    """A loaded model and how to feed it. ``pixel_area``: VGGT-Ω's input area per frame (VGGT takes width 518)."""

    def __init__(self, model: torch.nn.Module, kind: Kind, device: str, pixel_area: int = 518 * 392) -> None:
        self.model = model.to(device).eval()
        self.kind = kind
        self.device = device
        self.pixel_area = pixel_area

    def predict(self, frames: Sequence[np.ndarray]) -> PredictedCameras:
        """RGB uint8 frames ``[H, W, 3]`` of one size -> their cameras."""
        if self.kind == "vggt":
            images, geo = preprocess(frames, "crop", self.model.cfg.img_size)
            to_frame = geo.intrinsics_to_frame
            model_hw = geo.model_hw
        else:
            from annotate.trainer.predict import model_size, to_frame_grid

            h, w = frames[0].shape[:2]
            model_hw = model_size(h, w, self.pixel_area, self.model.cfg.patch_size)
            batch = np.stack([cv2.resize(f, model_hw[::-1], interpolation=cv2.INTER_AREA) for f in frames])
            images = torch.from_numpy(batch).permute(0, 3, 1, 2).float().div(255.0)

            def to_frame(k: np.ndarray) -> np.ndarray:
                return to_frame_grid(k, model_hw, (h, w))

        with torch.no_grad():
            encoding = self.model.cameras(images.to(self.device))
        extrinsics, intrinsics = pose_encoding.decode(encoding[0].double().cpu(), model_hw)
        return PredictedCameras(extrinsics.numpy(), to_frame(intrinsics.numpy()))


def resolve_device(device: str) -> str:
    """``auto`` -> ``cuda`` when a GPU is visible, else ``cpu``; other names pass through."""
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


def load_camera_predictor(weights: str | Path, device: str = "cpu", pixel_area: int = 518 * 392) -> CameraPredictor:
    """The predictor of local weights; the architecture follows from the keys (and a ``config.json`` beside
    VGGT weights that are not VGGT-1B's size). Raises :class:`CheckpointError` for other files."""
    device = resolve_device(device)
    path = weights_file(Path(weights))
    state = read_state_dict(path)
    kind = weights_kind(list(state))
    if kind == "vggt":
        model: torch.nn.Module = VGGT(vggt_config_beside(path))
        strict_load(model, {k: v for k, v in state.items() if not k.startswith("track_head.")}, str(path))
    else:
        from annotate.trainer.predict import model_from_state

        model = model_from_state(state, str(path))
    n_params = sum(p.numel() for p in model.parameters())
    log.info("initialiser weights %s: %s, %d parameters, on %s", path, kind, n_params, device)
    return CameraPredictor(model, kind, device, pixel_area)
