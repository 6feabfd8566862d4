"""Running a trained (or released) VGGT-Ω on videos or image folders, writing the unified layout.

Frames are resized (no crop) to the model's pixel area with sides rounded to multiples of 16; the predicted
cameras are mapped back to each frame's own pixel grid exactly (scale only) and the depth is resized back,
so ``annotate eval --pred OUT --gt GT`` scores a model exactly as it scores the pipeline. Each input becomes
``OUT/<input name>/``; the world frame is the first frame's camera and lengths are in the model's units.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from annotate.trainer.model import pose_encoding
from annotate.trainer.model.checkpoint import CheckpointError, read_state_dict, to_release_keys
from annotate.trainer.model.vggt_omega import PRESETS, VGGTOmega, preset
from stages.common.layout import Scene, write_scene
from stages.ingest.media import probe, read_frames

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class PredictConfig:
    """Inference settings."""

    pixel_area: int = 512 * 512
    """Model input H*W per frame; sides are rounded to multiples of the patch size."""
    max_frames: int = 24
    """Frames taken per input, evenly spaced over it."""
    device: str = "cpu"
    """Torch device."""


def load_model(checkpoint: str | Path, device: str = "cpu") -> VGGTOmega:
    """A VGGT-Ω from a run folder of ``annotate train`` (its newest checkpoint), a checkpoint folder, a
    ``model.safetensors``, or a released ``.pt``; the preset is found from the weights' shapes."""
    from annotate.trainer.camera_predictor import weights_file

    path = weights_file(Path(checkpoint))
    return model_from_state(read_state_dict(path), str(path)).to(device).eval()


def model_from_state(state: dict[str, torch.Tensor], source: str) -> VGGTOmega:
    """The VGGT-Ω preset whose width and depth ``state`` has, with ``state`` loaded strictly."""
    state = to_release_keys(state)
    width = state["aggregator.camera_token"].shape[-1]
    depth = 1 + max(int(k.split(".")[2]) for k in state if k.startswith("aggregator.frame_blocks."))
    names = [n for n, c in PRESETS.items() if (c.embed_dim, c.depth) == (width, depth)]
    if not names:
        raise CheckpointError(f"{source}: no preset has width {width} and {depth} blocks")
    model = VGGTOmega(preset(names[0]))
    model.load_state_dict(state, strict=True)
    return model


def model_size(h: int, w: int, area: int, patch: int = 16) -> tuple[int, int]:
    """The model-input ``(H', W')`` of an ``h x w`` frame: same aspect, area ``area``, multiples of ``patch``."""
    scale = math.sqrt(area / (h * w))
    return max(patch, round(h * scale / patch) * patch), max(patch, round(w * scale / patch) * patch)


def to_frame_grid(intrinsics: np.ndarray, model_hw: tuple[int, int], frame_hw: tuple[int, int]) -> np.ndarray:
    """Model-grid intrinsics (pixel centres at +0.5) -> the frame's grid, pixel centres at integer coordinates.

    A resize by ``(sx, sy)`` maps +0.5-convention coordinates by ``u' = sx·u``; undoing it divides rows 0 and 1.
    """
    k = np.array(intrinsics, dtype=np.float64, copy=True)
    sy, sx = model_hw[0] / frame_hw[0], model_hw[1] / frame_hw[1]
    k[..., 0, :] /= sx
    k[..., 1, :] /= sy
    k[..., 0, 2] -= 0.5
    k[..., 1, 2] -= 0.5
    return k


def predict_clip(model: VGGTOmega, source: str | Path, cfg: PredictConfig) -> Scene:
    """Cameras and depth of up to ``cfg.max_frames`` frames of one video or image folder."""
    info = probe(source, count="packets")
    n = info.n_frames
    take = min(n, cfg.max_frames)
    indices = sorted({round(i * (n - 1) / max(1, take - 1)) for i in range(take)})
    keys, frames = zip(*read_frames(source, indices, max_side=None, info=info), strict=True)
    h, w = frames[0].shape[:2]
    if any(f.shape[:2] != (h, w) for f in frames):
        raise ValueError(f"{source}: frames differ in size; predict takes one frame size per input")
    mh, mw = model_size(h, w, cfg.pixel_area, model.cfg.patch_size)
    batch = np.stack([cv2.resize(f, (mw, mh), interpolation=cv2.INTER_AREA) for f in frames])
    images = torch.from_numpy(batch).permute(0, 3, 1, 2).float().div(255.0).to(cfg.device)
    with torch.no_grad():
        out = model(images)
    extrinsics, intrinsics = pose_encoding.decode(out["pose_enc"][0].double(), (mh, mw))
    depth = out["depth"][0, ..., 0].cpu().numpy()
    depth = np.stack([cv2.resize(d, (w, h), interpolation=cv2.INTER_LINEAR) for d in depth]).astype(np.float32)
    names = [f"{i:05d}.png" for i in range(len(frames))]
    return Scene(
        image_names=names,
        cam_from_worlds=extrinsics.cpu().numpy(),
        intrinsics=to_frame_grid(intrinsics.cpu().numpy(), (mh, mw), (h, w)),
        images=list(frames),
        depths=depth,
        masks=np.ones(depth.shape, dtype=bool),
        sources=[k if isinstance(k, str) else int(k) for k in keys],
    )


def predict(checkpoint: str | Path, inputs: Sequence[str | Path], out: str | Path, cfg: PredictConfig) -> list[Path]:
    """Write one unified-layout scene per input under ``out``; returns their folders."""
    model = load_model(checkpoint, cfg.device)
    written = []
    for source in inputs:
        scene = predict_clip(model, source, cfg)
        target = Path(out) / Path(source).stem
        written.append(write_scene(target, scene))
        log.info("predicted %s -> %s (%d frames)", source, target, len(scene.image_names))
    return written
