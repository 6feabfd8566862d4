"""The supervised training loop: one process on a CPU, or ``torchrun`` with DDP on many.

A run folder holds ``config.json``, ``metrics.jsonl`` (one JSON object per logged step) and
``checkpoints/step-NNNNNNN/`` with ``model.safetensors`` and ``state.pt`` (optimizer, scheduler, step).
Batches and every random draw are functions of ``(seed, step)``, so a run killed at any point and resumed
from its last checkpoint ends with the same parameters as an uninterrupted one (bit for bit on a CPU).
The loss of a step is the mean of per-sample losses, so N processes with B samples each compute the same
gradient as one process with N·B samples.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import shutil
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
import torch.distributed as dist
from safetensors.torch import load_file, save_file
from torch import Tensor, nn
from tqdm import tqdm

from annotate.trainer.batches import BatchMaker, SampleConfig
from annotate.trainer.geometry import normalise_targets
from annotate.trainer.losses import LossConfig, training_loss
from annotate.trainer.model.pose_encoding import encode
from annotate.trainer.model.vggt_omega import VGGTOmega, preset
from annotate.trainer.optim import OptimConfig, lr_factor, make_optimizer

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on besides its data roots."""

    preset: str = "tiny"
    """VGGT-Ω size (``tiny``, ``200m``, ``500m``, ``1b``, ``10b``)."""
    steps: int = 1000
    """Optimizer steps of the run."""
    batch_size: int = 1
    """Samples per step per process."""
    seed: int = 0
    """Seed of the model initialisation and of every batch."""
    checkpointing: bool = False
    """Activation checkpointing of the encoder and aggregator."""
    init_from: str | None = None
    """A checkpoint (ours or a released VGGT-Ω file) to start from instead of a random model."""
    prior_init: bool = True
    """A random model's camera output starts at the data's prior (identity rotation, no translation, the
    median FoV of ``prior_samples`` training scenes) instead of at an arbitrary camera."""
    prior_samples: int = 32
    """Training scenes whose median FoV is the prior."""
    checkpoint_every: int = 100
    """Steps between checkpoints (the last step always writes one)."""
    keep_checkpoints: int = 2
    """Newest checkpoints kept on disk."""
    strategy: Literal["ddp", "fsdp"] = "ddp"
    """Data parallelism under ``torchrun``: DDP, or FSDP2 (``fully_shard`` per aggregator block and per head)."""
    log_every: int = 10
    """Steps between metric lines."""
    max_seconds: float | None = None
    """Wall-clock budget: the run checkpoints and stops after the first step past it, and its warm-up and
    decay follow the share of the budget spent instead of the step count (not bit-reproducible)."""
    sample: SampleConfig = field(default_factory=SampleConfig)
    """Frame choice and augmentation."""
    optim: OptimConfig = field(default_factory=OptimConfig)
    """Optimizer and schedule."""
    loss: LossConfig = field(default_factory=LossConfig)
    """Loss weights."""


PRIOR_STEP = 2**32 - 1  # a step no run reaches, so the prior's samples are not the first batches'


def set_camera_prior(model: VGGTOmega, maker: BatchMaker, samples: int, weight_scale: float = 0.1) -> Tensor:
    """Bias the camera branch's last layer to the encoding ``[0, 0, 0, 0, 0, 0, 1, fov_h, fov_w]`` (identity,
    the median FoVs in radians of the whole first frames of ``samples`` training scenes), zero its FoV
    weights and shrink the others by ``weight_scale``, so a random model predicts the prior; returns the
    median ``[fov_h, fov_w]``."""
    rng = np.random.default_rng([maker.seed, PRIOR_STEP])
    fovs = []
    for _ in range(samples):
        root = int(rng.choice(len(maker.sources), p=maker.weights))
        scene = maker.sources[root].load(maker.names[root][int(rng.integers(len(maker.names[root])))])
        h, w = scene["images"].shape[1:3]
        k = torch.as_tensor(scene["intrinsics"][:1], dtype=torch.float64)
        e = torch.as_tensor(scene["cam_from_worlds"][:1], dtype=torch.float64)
        fovs.append(encode(e, k, (h, w))[:, 7:])
    fov = torch.cat(fovs).median(dim=0).values.float()
    last = model.camera_head.camera_branch[-1]
    prior = torch.zeros(9)
    prior[6] = 1.0
    prior[7:] = (fov - model.camera_head.fov_offset).clamp_min(0.0)
    with torch.no_grad():
        last.weight.mul_(weight_scale)
        last.weight[7:].zero_()
        last.bias.copy_(prior)
    return fov


def _world() -> tuple[int, int]:
    if dist.is_available() and dist.is_initialized():
        return dist.get_rank(), dist.get_world_size()
    return 0, 1


def _init_distributed() -> bool:
    """Join the process group ``torchrun`` describes in the environment; False in a single process."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1 or dist.is_initialized():
        return False
    dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return True


def checkpoints(run: Path) -> list[Path]:
    """Complete checkpoint folders of a run, oldest first."""
    root = run / "checkpoints"
    found = [p for p in root.glob("step-*") if (p / "state.pt").is_file() and (p / "model.safetensors").is_file()]
    return sorted(found, key=lambda p: int(p.name.split("-")[1]))


def save_checkpoint(
    run: Path, step: int, tensors: dict[str, dict[str, torch.Tensor]], optimizer: dict, scheduler: dict, keep: int
) -> Path:
    """Write ``checkpoints/step-<step>`` atomically (temporary folder, then rename) and prune old ones.

    ``tensors`` maps file stems to state dicts (``model``, and ``teacher`` for self-supervision).
    """
    root = run / "checkpoints"
    root.mkdir(parents=True, exist_ok=True)
    final = root / f"step-{step:07d}"
    tmp = root / f".tmp-{final.name}"
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    for name, state in tensors.items():
        save_file({k: v.detach().cpu().contiguous() for k, v in state.items()}, str(tmp / f"{name}.safetensors"))
    torch.save({"step": step, "optimizer": optimizer, "scheduler": scheduler}, tmp / "state.pt")
    for f in tmp.iterdir():
        with open(f, "rb") as fh:
            os.fsync(fh.fileno())
    shutil.rmtree(final, ignore_errors=True)
    tmp.rename(final)
    for old in checkpoints(run)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
    return final


def _parallel(model: VGGTOmega, strategy: str) -> nn.Module:
    """The model wrapped for data parallelism across the process group."""
    if strategy == "ddp":
        return nn.parallel.DistributedDataParallel(model)
    from torch.distributed.fsdp import fully_shard

    agg = model.aggregator
    for block in [*agg.patch_embed.blocks, *agg.frame_blocks, *agg.inter_frame_blocks]:
        fully_shard(block)
    for head in (model.camera_head, model.dense_head):
        fully_shard(head)
    return fully_shard(model)


def _full_states(model: nn.Module, opt, sharded: bool) -> tuple[dict[str, torch.Tensor], dict]:
    """Unsharded model and optimizer state dicts (a collective under FSDP2: every rank calls it)."""
    if not sharded:
        return model.state_dict(), opt.state_dict()
    from torch.distributed.checkpoint.state_dict import (
        StateDictOptions,
        get_model_state_dict,
        get_optimizer_state_dict,
    )

    options = StateDictOptions(full_state_dict=True, cpu_offload=True)
    return get_model_state_dict(model, options=options), get_optimizer_state_dict(model, opt, options=options)


def _load_optimizer(model: nn.Module, opt, state: dict, sharded: bool) -> None:
    if not sharded:
        opt.load_state_dict(state)
        return
    from torch.distributed.checkpoint.state_dict import StateDictOptions, set_optimizer_state_dict

    set_optimizer_state_dict(model, opt, state, options=StateDictOptions(full_state_dict=True))


def _sample_loss(
    model: nn.Module, batch: dict[str, torch.Tensor], b: int, cfg: TrainConfig, step: int, index: int
) -> dict[str, torch.Tensor]:
    """Loss parts of sample ``b`` of the batch; its pair sampling is seeded by ``(seed, step, index)``."""
    one = {k: v[b : b + 1] for k, v in batch.items()}
    out = model(one["images"], return_tokens=cfg.loss.match > 0)
    targets = normalise_targets(one["depth"], one["valid"], one["extrinsics"], one["intrinsics"])
    torch.manual_seed((cfg.seed * 1_000_003 + step) * 65_537 + index)
    return training_loss(out, targets, one["intrinsics"], one["images"], cfg.loss)


def _accumulate(
    model: nn.Module, batch: dict[str, torch.Tensor], cfg: TrainConfig, step: int, indices: Sequence[int]
) -> dict[str, float]:
    """Forward and backward one sample at a time, gradients summed with weight 1/B (DDP synchronises on the
    last sample only). Each sample is computed alone, so the arithmetic does not depend on how many samples
    a process holds. Returns the mean of each loss part."""
    n = len(indices)
    means: dict[str, float] = {}
    for b, index in enumerate(indices):
        sync = b == n - 1 or not isinstance(model, nn.parallel.DistributedDataParallel)
        with contextlib.nullcontext() if sync else model.no_sync():  # FSDP2 reduces every backward
            parts = _sample_loss(model, batch, b, cfg, step, index)
            (parts["loss"] / n).backward()
        for k, v in parts.items():
            means[k] = means.get(k, 0.0) + float(v.detach()) / n
    return means


def _log_step(metrics, done: int, cfg: TrainConfig, lr: float, seconds: float, parts: dict, grad_norm) -> None:
    record: dict[str, Any] = {"step": done, "lr": lr, "seconds": seconds} | parts
    if grad_norm is not None:
        record["grad_norm"] = float(grad_norm)
    metrics.write(json.dumps(record) + "\n")
    metrics.flush()
    log.info("step %d/%d loss %.4f", done, cfg.steps, record["loss"])


def _any_rank(flag: bool, distributed: bool, device) -> bool:
    if not distributed:
        return flag
    t = torch.tensor([float(flag)], device=device)
    dist.all_reduce(t)
    return bool(t.item() > 0)


def train(cfg: TrainConfig, roots: Sequence[tuple[str | Path, float]], run: str | Path, resume: bool = False) -> Path:
    """Train for ``cfg.steps`` steps (or ``cfg.max_seconds``); returns the last checkpoint folder."""
    distributed = _init_distributed()
    rank, world = _world()
    sharded = distributed and cfg.strategy == "fsdp"
    run = Path(run)
    if rank == 0:
        run.mkdir(parents=True, exist_ok=True)
        config = {"train": dataclasses.asdict(cfg), "roots": [[str(r), w] for r, w in roots], "world_size": world}
        (run / "config.json").write_text(json.dumps(config, indent=2))
    device = torch.device("cuda", int(os.environ.get("LOCAL_RANK", 0))) if torch.cuda.is_available() else None
    torch.manual_seed(cfg.seed)
    model = VGGTOmega(preset(cfg.preset, checkpointing=cfg.checkpointing))
    if cfg.init_from:
        model.load_weights(cfg.init_from)
    elif cfg.prior_init and not (resume and checkpoints(run)):
        set_camera_prior(model, BatchMaker(roots, cfg.sample, seed=cfg.seed), cfg.prior_samples)
    found = checkpoints(run) if resume else []
    if not resume and checkpoints(run):
        raise ValueError(f"{run} already holds checkpoints: pass --resume to continue it, or choose a new --out")
    state = None
    if found:
        model.load_state_dict(load_file(str(found[-1] / "model.safetensors")))
        state = torch.load(found[-1] / "state.pt", map_location="cpu", weights_only=True)
        log.info("resuming %s from step %d", run, state["step"])
    elif resume:
        log.info("no checkpoint in %s: starting from step 0", run)
    if device is not None:
        model.to(device)
    wrapped = _parallel(model, cfg.strategy) if distributed else model
    opt, sched = make_optimizer(wrapped, cfg.optim, cfg.steps)
    start = 0
    if state is not None:
        _load_optimizer(wrapped, opt, state["optimizer"], sharded)
        sched.load_state_dict(state["scheduler"])
        start = int(state["step"])
    maker = BatchMaker(roots, cfg.sample, seed=cfg.seed)
    metrics = (run / "metrics.jsonl").open("a") if rank == 0 else None
    last_ckpt = found[-1] if found else None
    bar = tqdm(total=cfg.steps, initial=start, unit="step", disable=rank != 0 or not sys.stderr.isatty())
    t0 = time.perf_counter()
    for step in range(start, cfg.steps):
        indices = range(rank * cfg.batch_size, (rank + 1) * cfg.batch_size)
        batch = maker.batch(step, indices)
        if device is not None:
            batch = {k: v.to(device, non_blocking=True) for k, v in batch.items()}
        wrapped.train()
        opt.zero_grad(set_to_none=True)
        parts = _accumulate(wrapped, batch, cfg, step, indices)
        clip = cfg.optim.grad_clip
        grad_norm = nn.utils.clip_grad_norm_(wrapped.parameters(), clip) if clip > 0 else None
        opt.step()
        sched.step()
        if cfg.max_seconds is not None:  # a budget run: warm-up and decay follow the share of the budget spent
            share = min(1.0, (time.perf_counter() - t0) / cfg.max_seconds)
            factor = lr_factor(round(share * (cfg.steps - 1)), cfg.steps, cfg.optim)
            for group in opt.param_groups:
                group["lr"] = group["initial_lr"] * factor
        done = step + 1
        bar.update(1)
        bar.set_postfix(loss=f"{parts['loss']:.3f}")
        out_of_time = _any_rank(
            cfg.max_seconds is not None and time.perf_counter() - t0 > cfg.max_seconds, distributed, device
        )
        final = done == cfg.steps or out_of_time
        if metrics is not None and (done % cfg.log_every == 0 or final or step == start):
            grad = (
                None
                if grad_norm is None
                else float(grad_norm.full_tensor() if hasattr(grad_norm, "full_tensor") else grad_norm)
            )
            lr = max(g["lr"] for g in opt.param_groups)
            _log_step(metrics, done, cfg, lr, time.perf_counter() - t0, parts, grad)
        if done % cfg.checkpoint_every == 0 or final:
            model_state, opt_state = _full_states(wrapped if sharded else model, opt, sharded)
            if rank == 0:
                last_ckpt = save_checkpoint(
                    run, done, {"model": model_state}, opt_state, sched.state_dict(), cfg.keep_checkpoints
                )
            if distributed:
                dist.barrier()
        if out_of_time:
            log.info("time budget of %.0f s spent after %d steps", cfg.max_seconds, done)
            break
    bar.close()
    if metrics is not None:
        metrics.close()
    if distributed:
        dist.destroy_process_group()
    return last_ckpt if last_ckpt is not None else run / "checkpoints"
