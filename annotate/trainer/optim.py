"""AdamW with the encoder at a fraction of the learning rate, linear warm-up and cosine decay."""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn


@dataclass(frozen=True)
class OptimConfig:
    """Optimiser and schedule (the paper's supervised stage; self-supervision uses ``lr = 1e-4``)."""

    lr: float = 2e-4
    """Peak learning rate."""
    encoder_lr_scale: float = 0.1
    """The image encoder (``aggregator.patch_embed``) trains at this fraction of the rate."""
    warmup: float = 0.05
    """Share of the steps with a linear warm-up from 0."""
    final_lr_ratio: float = 0.0025
    """The cosine decays to this fraction of the peak (5e-7 of 2e-4, as released)."""
    weight_decay: float = 0.05
    """AdamW decoupled weight decay, not applied to norms, biases and tokens."""
    betas: tuple[float, float] = (0.9, 0.95)
    """AdamW betas."""
    grad_clip: float = 1.0
    """Global gradient-norm clip (the paper's 1.0); 0 disables it."""


def parameter_groups(model: nn.Module, cfg: OptimConfig) -> list[dict]:
    """Four groups: encoder / rest, each with and without weight decay (1-d tensors and tokens have none)."""
    groups: dict[tuple[bool, bool], list[nn.Parameter]] = {}
    for name, p in model.named_parameters():
        if not p.requires_grad:
            continue
        encoder = ".patch_embed." in f".{name}"
        decay = p.ndim > 1 and not name.endswith("_token") and not name.endswith("_tokens")
        groups.setdefault((encoder, decay), []).append(p)
    out = []
    for (encoder, decay), params in sorted(groups.items()):
        scale = cfg.encoder_lr_scale if encoder else 1.0
        out.append(
            {"params": params, "lr": cfg.lr * scale, "lr_scale": scale, "weight_decay": cfg.weight_decay * decay}
        )
    return out


def lr_factor(step: int, total: int, cfg: OptimConfig) -> float:
    """Multiplier of the peak rate at ``step`` (0-based) of ``total``."""
    warm = max(1, round(cfg.warmup * total))
    if step < warm:
        return (step + 1) / warm
    progress = min(1.0, (step - warm) / max(1, total - warm))
    return cfg.final_lr_ratio + (1 - cfg.final_lr_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


def make_optimizer(model: nn.Module, cfg: OptimConfig, total_steps: int):
    """``(AdamW, LambdaLR)`` for ``total_steps`` steps."""
    opt = torch.optim.AdamW(parameter_groups(model, cfg), lr=cfg.lr, betas=cfg.betas)
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: lr_factor(s, total_steps, cfg))
    return opt, sched
