"""Self-supervised training on unlabelled video: a student and an EMA teacher, both from a supervised checkpoint.

Each sample is seen twice with independent augmentations (colour jitter, blur, patch masking, a quarter-turn
rotation and a frame reordering, which changes the reference frame). After restoring both to the original
order and orientation, the student matches the teacher's tokens at the cached layers (L2 on layer-normalised
tokens) and regresses the teacher's cameras (relative to original frame 0, scale-free) and depth (divided by
its median). The camera and dense heads are frozen; the teacher follows ``θ_T ← m θ_T + (1 - m) θ_S``.
Unlabelled input: the ingested frames of pipeline workdirs (``clips/*/ingest-*/frames``), rejected clips too.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import torch
import torch.nn.functional as F
from safetensors.torch import load_file

from annotate.trainer.batches import SampleConfig, augment, frame_size
from annotate.trainer.model import pose_encoding
from annotate.trainer.optim import OptimConfig, make_optimizer
from annotate.trainer.predict import load_model
from annotate.trainer.train import checkpoints, save_checkpoint
from annotate.trainer.views import View, relative_cameras

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class SelfSupConfig:
    """The self-supervised stage (the paper's: momentum 0.999, peak lr 1e-4, heads frozen)."""

    init_from: str = ""
    """Supervised checkpoint both networks start from (a folder of ``annotate train`` or a weight file)."""
    steps: int = 500
    """Optimizer steps."""
    seed: int = 0
    """Seed of every sample and augmentation."""
    momentum: float = 0.999
    """EMA momentum m of the teacher."""
    frames: tuple[int, int] = (2, 8)
    """Frames per sample."""
    pixel_area: int = 512 * 512
    """H*W of every frame."""
    aspect: tuple[float, float] = (0.33, 1.33)
    """Range of H/W."""
    rotate: bool = True
    """Random quarter turns, independent per view."""
    reorder: bool = True
    """Random frame orders, independent per view."""
    feature_weight: float = 1.0
    """Weight of the token L2."""
    camera_weight: float = 1.0
    """Weight of the camera regression to the teacher."""
    depth_weight: float = 1.0
    """Weight of the depth regression to the teacher."""
    optim: OptimConfig = field(default_factory=lambda: OptimConfig(lr=1e-4))
    """Optimizer and schedule."""
    checkpoint_every: int = 100
    """Steps between checkpoints."""
    keep_checkpoints: int = 2
    """Newest checkpoints kept."""
    log_every: int = 10
    """Steps between metric lines."""


def frame_folders(workdirs: Sequence[str | Path]) -> list[Path]:
    """Every clip's ingested frame folder with at least two frames, newest artifact per clip."""
    found = []
    for w in workdirs:
        for clip in sorted((Path(w) / "clips").glob("*")):
            dirs = [d / "frames" for d in clip.glob("ingest-*") if len(list((d / "frames").glob("*.png"))) >= 2]
            if dirs:
                found.append(max(dirs, key=lambda d: d.stat().st_mtime))
    return found


def load_frames(folder: Path, cfg: SelfSupConfig, rng: np.random.Generator) -> torch.Tensor:
    """A local window of frames of one clip, centre-cropped and resized: ``[S, 3, H, W]`` in [0, 1]."""
    files = sorted(folder.glob("*.png"))
    count = min(int(rng.integers(cfg.frames[0], cfg.frames[1] + 1)), len(files))
    start = int(rng.integers(0, len(files) - count + 1))
    h, w = frame_size(cfg.pixel_area, float(rng.uniform(*cfg.aspect)), 16)
    out = []
    for f in files[start : start + count]:
        img = cv2.cvtColor(cv2.imread(str(f), cv2.IMREAD_COLOR), cv2.COLOR_BGR2RGB)
        ih, iw = img.shape[:2]
        scale = max(h / ih, w / iw)
        ch, cw = min(ih, round(h / scale)), min(iw, round(w / scale))
        y0, x0 = (ih - ch) // 2, (iw - cw) // 2
        out.append(cv2.resize(img[y0 : y0 + ch, x0 : x0 + cw], (w, h), interpolation=cv2.INTER_AREA))
    return torch.from_numpy(np.stack(out)).permute(0, 3, 1, 2).float() / 255.0


def _view(frames: int, cfg: SelfSupConfig, rng: np.random.Generator) -> View:
    perm = torch.from_numpy(rng.permutation(frames)) if cfg.reorder else torch.arange(frames)
    return View(perm=perm.long(), k=int(rng.integers(4)) if cfg.rotate else 0)


def _augmented(images: torch.Tensor, view: View, rng: np.random.Generator) -> torch.Tensor:
    x = view.apply(images).clone()
    augment(x, torch.ones(x.shape[0], *x.shape[-2:], dtype=torch.bool), SampleConfig(), rng)
    if rng.random() < 0.5:  # blur, sigma 0.1-2 px
        sigma = float(rng.uniform(0.1, 2.0))
        x = torch.from_numpy(np.stack([cv2.GaussianBlur(f.permute(1, 2, 0).numpy(), (0, 0), sigma) for f in x]))
        x = x.permute(0, 3, 1, 2).contiguous()
    return x


def _restored(model, images: torch.Tensor, view: View) -> dict[str, torch.Tensor | list]:
    out = model(images[None], return_tokens=True)
    h, w = images.shape[-2:]
    patch = model.cfg.patch_size
    grid_view = (h // patch, w // patch)
    grid = (grid_view[1], grid_view[0]) if view.k % 2 else grid_view
    ext, _ = pose_encoding.decode(out["pose_enc"][0], (h, w))
    tokens = [None if t is None else view.restore_tokens(t[0], grid, out["patch_start"]) for t in out["tokens"]]
    return {
        "tokens": tokens,
        "cameras": relative_cameras(view.restore_cameras(ext)),
        "fov": view.restore_fov(out["pose_enc"][0, :, 7:]),
        "depth": view.restore_maps(out["depth"][0, ..., 0]),
    }


def selfsup_loss(student, teacher, images: torch.Tensor, cfg: SelfSupConfig, rng: np.random.Generator) -> dict:
    """Loss parts of one ``[S, 3, H, W]`` sample seen by both networks in independent views."""
    vt, vs = _view(images.shape[0], cfg, rng), _view(images.shape[0], cfg, rng)
    xt, xs = _augmented(images, vt, rng), _augmented(images, vs, rng)
    with torch.no_grad():
        t = _restored(teacher, xt, vt)
    s = _restored(student, xs, vs)
    feats = [
        F.mse_loss(F.layer_norm(a.float(), a.shape[-1:]), F.layer_norm(b.float(), b.shape[-1:]))
        for a, b in zip(s["tokens"], t["tokens"], strict=True)
        if a is not None
    ]
    camera = (s["cameras"] - t["cameras"]).abs().mean() + (s["fov"] - t["fov"]).abs().mean()
    norm = lambda d: d / d.flatten().median().clamp(min=1e-6)  # noqa: E731
    depth = (norm(s["depth"]) - norm(t["depth"])).abs().mean()
    parts = {"feature": torch.stack(feats).mean(), "camera": camera, "depth": depth}
    parts["loss"] = cfg.feature_weight * parts["feature"] + cfg.camera_weight * camera + cfg.depth_weight * depth
    return parts


@torch.no_grad()
def ema_update(teacher: torch.nn.Module, student: torch.nn.Module, momentum: float) -> None:
    """``θ_T ← m θ_T + (1 - m) θ_S`` for every parameter."""
    for pt, ps in zip(teacher.parameters(), student.parameters(), strict=True):
        pt.mul_(momentum).add_(ps.detach(), alpha=1 - momentum)


def train_selfsup(cfg: SelfSupConfig, workdirs: Sequence[str | Path], run: str | Path, resume: bool = False) -> Path:
    """Run the self-supervised stage; returns the last checkpoint folder (``model`` = student, ``teacher``)."""
    if not cfg.init_from:
        raise ValueError("self-supervised training starts from a supervised checkpoint: set init_from")
    folders = frame_folders(workdirs)
    if not folders:
        raise ValueError(f"no ingested frames under {', '.join(map(str, workdirs))} (clips/*/ingest-*/frames)")
    run = Path(run)
    run.mkdir(parents=True, exist_ok=True)
    (run / "config.json").write_text(
        json.dumps({"selfsup": dataclasses.asdict(cfg), "workdirs": list(map(str, workdirs))})
    )
    student = load_model(cfg.init_from)
    for head in (student.camera_head, student.dense_head):
        head.requires_grad_(False)
    teacher = copy.deepcopy(student).requires_grad_(False)
    opt, sched = make_optimizer(student, cfg.optim, cfg.steps)
    start = 0
    found = checkpoints(run) if resume else []
    if found:
        student.load_state_dict(load_file(str(found[-1] / "model.safetensors")))
        teacher.load_state_dict(load_file(str(found[-1] / "teacher.safetensors")))
        state = torch.load(found[-1] / "state.pt", weights_only=True)
        opt.load_state_dict(state["optimizer"])
        sched.load_state_dict(state["scheduler"])
        start = int(state["step"])
    last = found[-1] if found else run / "checkpoints"
    t0 = time.perf_counter()
    with (run / "metrics.jsonl").open("a") as metrics:
        for step in range(start, cfg.steps):
            rng = np.random.default_rng([cfg.seed, step])
            torch.manual_seed(cfg.seed * 1_000_003 + step)
            images = load_frames(folders[int(rng.integers(len(folders)))], cfg, rng)
            student.train()
            teacher.eval()
            parts = selfsup_loss(student, teacher, images, cfg, rng)
            opt.zero_grad(set_to_none=True)
            parts["loss"].backward()
            if cfg.optim.grad_clip > 0:
                torch.nn.utils.clip_grad_norm_(student.parameters(), cfg.optim.grad_clip)
            opt.step()
            sched.step()
            ema_update(teacher, student, cfg.momentum)
            done = step + 1
            if done % cfg.log_every == 0 or done == cfg.steps or step == start:
                record = {"step": done, "seconds": time.perf_counter() - t0} | {
                    k: float(v.detach()) for k, v in parts.items()
                }
                metrics.write(json.dumps(record) + "\n")
                metrics.flush()
            if done % cfg.checkpoint_every == 0 or done == cfg.steps:
                tensors = {"model": student.state_dict(), "teacher": teacher.state_dict()}
                last = save_checkpoint(run, done, tensors, opt.state_dict(), sched.state_dict(), cfg.keep_checkpoints)
    return last
