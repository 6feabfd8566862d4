"""FLOPs and training-activation bytes of a model at a frame count and resolution, on the meta device.

Nothing is allocated: modules are built under ``torch.device("meta")`` and run on meta tensors.
FLOPs come from ``torch.utils.flop_counter`` (attention counted as its two matmuls forward and four
backward). Activation bytes are the distinct storages autograd saves for backward in one forward pass of
one sample (batch 1), parameters excluded, with attention run as the fused kernel a real run uses; under
activation checkpointing the inputs each checkpointed layer keeps are counted too.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch import Tensor, nn
from torch.utils.flop_counter import FlopCounterMode

from annotate.trainer.model.aggregator import Aggregator
from annotate.trainer.model.layers import CHECKPOINT_INPUT_HOOK, FUSED_ATTENTION_ON_META, Block


@dataclass(frozen=True)
class Flops:
    """Floating-point operations (multiply and add counted separately) of one step."""

    forward: int
    backward: int

    @property
    def total(self) -> int:
        return self.forward + self.backward


def _meta_frames(frames: int, height: int, width: int) -> Tensor:
    return torch.rand(1, frames, 3, height, width, device="meta")


def _scalar(out: object) -> Tensor:
    """Sum of every floating tensor in a model output (nested lists/dicts), a stand-in loss."""
    if isinstance(out, Tensor):
        return out.float().sum() if out.is_floating_point() else torch.zeros((), device=out.device)
    if isinstance(out, dict):
        out = list(out.values())
    if isinstance(out, list | tuple):
        parts = [_scalar(o) for o in out if o is not None]
        return torch.stack(parts).sum() if parts else torch.zeros(())
    return torch.zeros((), device="meta")


def count_flops(build: Callable[[], nn.Module], frames: int, height: int, width: int, backward: bool = True) -> Flops:
    """FLOPs of ``build()(images)`` on ``[1, frames, 3, height, width]``, forward and (optionally) backward."""
    with torch.device("meta"):
        module = build()
    images = _meta_frames(frames, height, width)
    with FlopCounterMode(display=False) as fwd:
        loss = _scalar(module(images))
    bwd_total = 0
    if backward:
        with FlopCounterMode(display=False) as bwd:
            loss.backward()
        bwd_total = bwd.get_total_flops()
    return Flops(forward=fwd.get_total_flops(), backward=bwd_total)


def aggregator_flops(aggregator: Callable[[], Aggregator], frames: int, height: int, width: int) -> dict[str, Flops]:
    """Forward + backward FLOPs of the whole aggregator and of its image encoder alone."""
    with torch.device("meta"):
        agg = aggregator()
    whole = count_flops(lambda: agg, frames, height, width)
    encoder = count_flops(lambda: _EncoderOnly(agg), frames, height, width)
    blocks = Flops(whole.forward - encoder.forward, whole.backward - encoder.backward)
    return {"aggregator": whole, "encoder": encoder, "attention_blocks": blocks}


def layer_flops(
    embed_dim: int, num_heads: int, mlp_ratio: float, special: int, frames: int, grid: tuple[int, int]
) -> dict[str, Flops]:
    """Forward + backward FLOPs of one aggregator layer of each kind for ``frames`` frames of ``grid`` patches.

    ``frame``: attention within each frame over ``special + h*w`` tokens; ``global``: over all frames' tokens;
    ``register``: over the ``special`` camera + register tokens of all frames.
    """
    tokens = special + grid[0] * grid[1]
    shapes = {"frame": (frames, tokens), "global": (1, frames * tokens), "register": (1, frames * special)}
    out = {}
    for kind, (batch, n) in shapes.items():
        with torch.device("meta"):
            block = Block(embed_dim, num_heads, mlp_ratio=mlp_ratio, qk_norm=True, mask_k_bias=True)
        x = torch.rand(batch, n, embed_dim, device="meta")
        out[kind] = _block_flops(block, x)
    return out


def _block_flops(block: nn.Module, x: Tensor) -> Flops:
    with FlopCounterMode(display=False) as fwd:
        loss = block(x).sum()
    with FlopCounterMode(display=False) as bwd:
        loss.backward()
    return Flops(fwd.get_total_flops(), bwd.get_total_flops())


class _EncoderOnly(nn.Module):
    def __init__(self, agg: Aggregator) -> None:
        super().__init__()
        self.agg = agg

    def forward(self, images: Tensor) -> Tensor:
        return self.agg.embed(images)


def activation_bytes(build: Callable[[], nn.Module], frames: int, height: int, width: int) -> int:
    """Bytes autograd saves for backward in one training forward of one ``frames``-frame sample."""
    with torch.device("meta"):
        module = build()
    module.train()
    params = {p.untyped_storage()._cdata for p in module.parameters()}
    params |= {b.untyped_storage()._cdata for b in module.buffers()}
    seen: dict[int, int] = {}

    def pack(t: Tensor) -> Tensor:
        storage = t.untyped_storage()
        if storage._cdata not in params:
            seen[storage._cdata] = storage.nbytes()
        return t

    images = _meta_frames(frames, height, width)
    fused, kept = FUSED_ATTENTION_ON_META.set(True), CHECKPOINT_INPUT_HOOK.set(pack)
    try:
        with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
            module(images)
    finally:
        FUSED_ATTENTION_ON_META.reset(fused)
        CHECKPOINT_INPUT_HOOK.reset(kept)
    return sum(seen.values())
