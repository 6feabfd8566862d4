"""Training samples from exported scenes: frame choice, aspect-ratio crop at a fixed pixel area, augmentation.

Every random choice of a sample comes from a generator seeded by ``(seed, step, index)``: the same step
gives the same batch on any number of processes and after a resume, with no data-loader state to save.
Output tensors (float32): images ``[B, S, 3, H, W]`` in [0, 1], depth ``[B, S, H, W]`` (0 = invalid), valid
``[B, S, H, W]`` bool, extrinsics ``[B, S, 3, 4]`` camera-from-world (OpenCV), intrinsics ``[B, S, 3, 3]``
in pixels with pixel centres at +0.5. H and W are multiples of the patch size.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import kornia.enhance as ke
import numpy as np
import torch

from annotate.trainer.data import LayoutSource, SceneDict, SceneSource, select_views
from stages.common.layout import SEQUENCE_LIST_FILE, is_scene_dir


@dataclass(frozen=True)
class SampleConfig:
    """How a training sample is drawn and augmented."""

    frames: tuple[int, int] = (1, 24)
    """Frames per sample, drawn uniformly from this range for each step (the paper's [1, 24])."""
    pixel_area: int = 512 * 512
    """Target H*W of every frame; H and W are rounded to the patch size."""
    aspect: tuple[float, float] = (0.33, 1.33)
    """Range of H/W drawn for each step (the paper's [0.33, 1.33])."""
    patch: int = 16
    """H and W are multiples of this."""
    random_crop: bool = False
    """With ``augment``, crops are placed at random, which moves the principal point off the image centre
    that the camera encoding assumes; False: every crop is centred on the frame's principal point."""
    window: int = 2
    """Without a ranking, frames come from a local temporal window of ``window`` times the frame count."""
    color_jitter: tuple[float, float, float, float] = (0.5, 0.5, 0.5, 0.1)
    """Brightness, contrast, saturation and hue jitter (the paper's, PyTorch's convention)."""
    jitter_p: float = 0.9
    """Probability that a frame is colour-jittered."""
    grayscale_p: float = 0.05
    """Probability that a frame is turned to grey."""
    mask_p: float = 0.05
    """Probability that a frame gets a black rectangle whose pixels carry no depth (the paper's 0.05)."""
    mask_size: tuple[int, int] = (32, 128)
    """Side range of that rectangle in pixels (the paper's [32, 128])."""
    augment: bool = True
    """False: crops and resizes only (evaluation, overfitting tests)."""
    random_anchor: bool = True
    """The reference frame is a random frame of the scene; False: its first frame, others in order."""


def to_half_pixel(intrinsics: np.ndarray) -> np.ndarray:
    """Intrinsics with pixel centres at integer coordinates (the data source's) -> centres at +0.5."""
    k = np.array(intrinsics, dtype=np.float64, copy=True)
    k[..., 0, 2] += 0.5
    k[..., 1, 2] += 0.5
    return k


def open_root(path: str | Path) -> SceneSource | LayoutSource:
    """An export root (layout or shards), or an ``annotate synth`` folder (its ``gt/`` scenes)."""
    path = Path(path)
    gt = path / "gt"
    if not (path / SEQUENCE_LIST_FILE).is_file() and gt.is_dir() and not (path / "shards").is_dir():
        names = sorted(p.name for p in gt.iterdir() if is_scene_dir(p))
        if not names:
            raise ValueError(f"{path} has a gt/ folder without scenes")
        return LayoutSource(gt, names)
    return SceneSource(path)


def frame_size(area: int, aspect: float, patch: int) -> tuple[int, int]:
    """``(H, W)`` multiples of ``patch`` with ``H/W ≈ aspect`` and ``H*W ≈ area``."""
    w = max(patch, round(math.sqrt(area / aspect) / patch) * patch)
    h = max(patch, round(w * aspect / patch) * patch)
    return h, w


def choose_frames(
    scene: SceneDict, count: int, window: int, rng: np.random.Generator, random_anchor: bool = True
) -> list[int]:
    """``count`` frames: an anchor first (the reference frame), then others by ranking or from a local window."""
    n = len(scene["names"])
    count = min(count, n)
    if not random_anchor:
        return list(range(count))
    anchor = int(rng.integers(n))
    ranking = scene.get("ranking")
    if ranking is not None and count > 1:
        pool = [int(i) for i in ranking[anchor] if int(i) != anchor][: max(count - 1, 2 * (count - 1))]
    else:
        half = max(count, window * count) // 2
        pool = [i for i in range(max(0, anchor - half), min(n, anchor + half + 1)) if i != anchor]
    others = rng.choice(pool, size=min(count - 1, len(pool)), replace=False).tolist() if count > 1 else []
    return [anchor, *sorted(int(i) for i in others)]


def crop_resize(
    scene: SceneDict,
    hw: tuple[int, int],
    rng: np.random.Generator,
    random_place: bool = False,
) -> dict[str, np.ndarray]:
    """Crop every frame to the aspect of ``hw``, centred on its principal point (clamped to the frame) or
    placed at random with ``random_place``, and resize to ``hw``."""
    h, w = hw
    images, depths, valid, ks = [], [], [], []
    k_all = to_half_pixel(scene["intrinsics"])
    for f, img in enumerate(scene["images"]):
        ih, iw = img.shape[:2]
        scale = max(h / ih, w / iw)
        ch, cw = min(ih, round(h / scale)), min(iw, round(w / scale))
        if random_place:
            y0, x0 = int(rng.integers(0, ih - ch + 1)), int(rng.integers(0, iw - cw + 1))
        else:
            cx, cy = k_all[f][0, 2], k_all[f][1, 2]
            y0 = min(max(math.floor(cy - ch / 2), 0), ih - ch)
            x0 = min(max(math.floor(cx - cw / 2), 0), iw - cw)
        sx, sy = w / cw, h / ch
        images.append(cv2.resize(img[y0 : y0 + ch, x0 : x0 + cw], (w, h), interpolation=cv2.INTER_AREA))
        d = scene["depths"][f][y0 : y0 + ch, x0 : x0 + cw] if scene["depths"] is not None else np.zeros((ch, cw))
        m = d > 0
        if scene["masks"] is not None:
            m &= scene["masks"][f][y0 : y0 + ch, x0 : x0 + cw]
        depths.append(cv2.resize(np.where(m, d, 0).astype(np.float32), (w, h), interpolation=cv2.INTER_NEAREST))
        valid.append(cv2.resize(m.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST).astype(bool))
        k = k_all[f].copy()
        k[0, 2] -= x0
        k[1, 2] -= y0
        k[0] *= sx
        k[1] *= sy
        ks.append(k)
    depth = np.stack(depths)
    return {
        "images": np.stack(images),
        "depth": depth,
        "valid": np.stack(valid) & (depth > 0),
        "extrinsics": np.asarray(scene["cam_from_worlds"], dtype=np.float64),
        "intrinsics": np.stack(ks),
    }


def _grey(x: torch.Tensor) -> torch.Tensor:
    """ITU-R 601 luma ``[..., 1, H, W]`` of RGB ``[..., 3, H, W]``."""
    return (0.299 * x[:, 0:1] + 0.587 * x[:, 1:2] + 0.114 * x[:, 2:3]).contiguous()


def augment(images: torch.Tensor, valid: torch.Tensor, cfg: SampleConfig, rng: np.random.Generator) -> None:
    """Colour jitter, grayscale and patch masking in place on ``[S, 3, H, W]`` images and ``[S, H, W]`` valid."""
    b, c, s, hue = cfg.color_jitter
    h, w = images.shape[-2:]
    for f in range(images.shape[0]):
        x = images[f : f + 1]
        if rng.random() < cfg.jitter_p:
            x = (x * float(rng.uniform(1 - b, 1 + b))).clamp(0, 1)
            grey = _grey(x)
            x = ((x - grey.mean()) * float(rng.uniform(1 - c, 1 + c)) + grey.mean()).clamp(0, 1)
            x = ((x - _grey(x)) * float(rng.uniform(1 - s, 1 + s)) + _grey(x)).clamp(0, 1)
            x = ke.adjust_hue(x, float(rng.uniform(-hue, hue)) * 2 * math.pi)
        if rng.random() < cfg.grayscale_p:
            x = _grey(x).expand_as(x)
        images[f] = x[0].clamp(0, 1)
        if rng.random() < cfg.mask_p:
            mh, mw = (int(rng.integers(cfg.mask_size[0], cfg.mask_size[1] + 1)) for _ in range(2))
            y0, x0 = int(rng.integers(0, max(1, h - mh + 1))), int(rng.integers(0, max(1, w - mw + 1)))
            images[f, :, y0 : y0 + mh, x0 : x0 + mw] = 0.0
            valid[f, y0 : y0 + mh, x0 : x0 + mw] = False


class BatchMaker:
    """Batches for step ``step`` from several roots mixed by weight (e.g. 80 % synthetic, 20 % real)."""

    def __init__(self, roots: Sequence[tuple[str | Path, float]], cfg: SampleConfig, seed: int = 0) -> None:
        if not roots:
            raise ValueError("give at least one data root")
        self.sources = [open_root(r) for r, _ in roots]
        self.names = [s.scene_names() for s in self.sources]
        for (root, _), names in zip(roots, self.names, strict=True):
            if not names:
                raise ValueError(f"data root {root} holds no scenes")
        weights = np.array([w for _, w in roots], dtype=np.float64)
        if (weights <= 0).any():
            raise ValueError("root weights must be positive")
        self.weights = weights / weights.sum()
        self.cfg = cfg
        self.seed = seed

    def step_shape(self, step: int) -> tuple[int, tuple[int, int]]:
        """Frames per sample and ``(H, W)`` of every sample of ``step``."""
        rng = np.random.default_rng([self.seed, step])
        frames = int(rng.integers(self.cfg.frames[0], self.cfg.frames[1] + 1))
        aspect = float(rng.uniform(*self.cfg.aspect))
        return frames, frame_size(self.cfg.pixel_area, aspect, self.cfg.patch)

    def sample(self, step: int, index: int) -> dict[str, torch.Tensor]:
        """Sample ``index`` of the global batch of ``step``."""
        frames, hw = self.step_shape(step)
        rng = np.random.default_rng([self.seed, step, index])
        root = int(rng.choice(len(self.sources), p=self.weights))
        name = self.names[root][int(rng.integers(len(self.names[root])))]
        scene = self.sources[root].load(name)
        scene = select_views(scene, choose_frames(scene, frames, self.cfg.window, rng, self.cfg.random_anchor))
        arrays = crop_resize(scene, hw, rng, random_place=self.cfg.augment and self.cfg.random_crop)
        images = torch.from_numpy(arrays["images"]).permute(0, 3, 1, 2).float() / 255.0
        valid = torch.from_numpy(arrays["valid"])
        if self.cfg.augment:
            augment(images, valid, self.cfg, rng)
        depth = torch.from_numpy(arrays["depth"]).float() * valid
        return {
            "images": images,
            "depth": depth,
            "valid": valid,
            "extrinsics": torch.from_numpy(arrays["extrinsics"]).float(),
            "intrinsics": torch.from_numpy(arrays["intrinsics"]).float(),
        }

    def batch(self, step: int, indices: Sequence[int]) -> dict[str, torch.Tensor]:
        """The samples ``indices`` of ``step`` stacked to ``[B, S, ...]`` (a scene shorter than S pads by repeating)."""
        samples = [self.sample(step, i) for i in indices]
        frames = max(s["images"].shape[0] for s in samples)
        out = {}
        for key in samples[0]:
            parts = []
            for s in samples:
                t = s[key]
                if t.shape[0] < frames:
                    t = torch.cat([t, t[-1:].expand(frames - t.shape[0], *t.shape[1:])])
                parts.append(t)
            out[key] = torch.stack(parts)
        return out
