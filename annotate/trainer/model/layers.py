"""Transformer building blocks shared by VGGT-Ω and the original VGGT.

Tokens are ``[B, N, C]`` float tensors. Attention heads split ``C`` into ``num_heads`` slices of
``C // num_heads``; q, k and v are the three consecutive ``C``-wide thirds of the fused ``qkv`` projection.
Module and parameter names follow the released checkpoints, so their state dicts load strictly.
"""

from __future__ import annotations

from collections.abc import Callable
from contextvars import ContextVar
from typing import Any, Protocol

import torch
import torch.nn.functional as F
from torch import Tensor, nn
from torch.utils.checkpoint import checkpoint

FUSED_ATTENTION_ON_META: ContextVar[bool] = ContextVar("fused_attention_on_meta", default=False)
"""When set, attention on meta tensors runs as the fused (flash) kernel, so that saved-tensor accounting sees
what a real CPU or CUDA run keeps for backward (q, k, v, output, log-sum-exp), not the unfused N x N matrix."""


def attention(q: Tensor, k: Tensor, v: Tensor) -> Tensor:
    """Softmax attention ``[B, heads, N, D]`` x3 -> ``[B, heads, N, D]``, scale 1/sqrt(D)."""
    if q.is_meta and FUSED_ATTENTION_ON_META.get():
        return torch.ops.aten._scaled_dot_product_flash_attention_for_cpu(q, k, v)[0]
    return F.scaled_dot_product_attention(q, k, v)


CHECKPOINT_INPUT_HOOK: ContextVar[Callable[[Tensor], Any] | None] = ContextVar("checkpoint_input_hook", default=None)
"""Called with every tensor that activation checkpointing keeps for the recomputation (accounting only)."""


def checkpointed(fn: Callable[..., Any], *args: Any) -> Any:
    """``fn(*args)`` under non-reentrant activation checkpointing: only ``args`` are kept for backward."""
    hook = CHECKPOINT_INPUT_HOOK.get()
    if hook is not None:
        for a in args:
            if isinstance(a, Tensor):
                hook(a)
    return checkpoint(fn, *args, use_reentrant=False)


class Rotary(Protocol):
    """A rotary position table: rotates q or k ``[B, heads, N, D]`` over its last ``len(self)`` tokens."""

    def apply(self, x: Tensor) -> Tensor: ...


class LayerScale(nn.Module):
    """Per-channel residual scale ``x * gamma``."""

    def __init__(self, dim: int, init_values: float) -> None:
        super().__init__()
        self.init_values = init_values
        self.gamma = nn.Parameter(torch.full((dim,), float(init_values)))

    def reset_parameters(self) -> None:
        nn.init.constant_(self.gamma, self.init_values)

    def forward(self, x: Tensor) -> Tensor:
        return x * self.gamma


class Mlp(nn.Module):
    """Two linear layers with a GELU between them (``fc1``, ``fc2``)."""

    def __init__(self, dim: int, hidden: int, out: int | None = None, bias: bool = True) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden, bias=bias)
        self.act = nn.GELU()
        self.fc2 = nn.Linear(hidden, out or dim, bias=bias)

    def forward(self, x: Tensor) -> Tensor:
        return self.fc2(self.act(self.fc1(x)))


class KMaskedBiasLinear(nn.Linear):
    """The fused qkv projection of DINOv3-style blocks: the k third of the bias is multiplied by zero.

    ``bias_mask`` is a persistent buffer (the released checkpoints store it): 1 on the q and v rows,
    0 on the k rows. Softmax is invariant to a bias on k, so the mask removes a redundant parameter.
    """

    def __init__(self, in_features: int, out_features: int, bias: bool = True) -> None:
        super().__init__(in_features, out_features, bias=bias)
        if out_features % 3:
            raise ValueError(f"qkv projection needs a multiple of 3 outputs, got {out_features}")
        if bias:
            self.register_buffer("bias_mask", torch.empty(out_features))
            self.reset_bias_mask()

    def reset_bias_mask(self) -> None:
        third = self.out_features // 3
        with torch.no_grad():
            self.bias_mask.fill_(1.0)
            self.bias_mask[third : 2 * third] = 0.0

    def forward(self, x: Tensor) -> Tensor:
        bias = None if self.bias is None else self.bias * self.bias_mask.to(self.bias.dtype)
        return F.linear(x, self.weight, bias)


class Attention(nn.Module):
    """Multi-head self-attention with optional QK-norm (LayerNorm over each head) and rotary positions.

    Keys: ``q_norm``, ``k_norm`` (only with ``qk_norm``), ``qkv``, ``proj``.
    """

    def __init__(
        self,
        dim: int,
        num_heads: int,
        *,
        qk_norm: bool,
        mask_k_bias: bool,
        qk_norm_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"width {dim} is not divisible by {num_heads} heads")
        self.num_heads = num_heads
        head_dim = dim // num_heads
        self.q_norm = nn.LayerNorm(head_dim, eps=qk_norm_eps) if qk_norm else None
        self.k_norm = nn.LayerNorm(head_dim, eps=qk_norm_eps) if qk_norm else None
        self.qkv = KMaskedBiasLinear(dim, 3 * dim) if mask_k_bias else nn.Linear(dim, 3 * dim)
        self.proj = nn.Linear(dim, dim)

    def forward(self, x: Tensor, rope: Rotary | None = None) -> Tensor:
        batch, tokens, dim = x.shape
        qkv = self.qkv(x).reshape(batch, tokens, 3, self.num_heads, dim // self.num_heads)
        q, k, v = qkv.permute(2, 0, 3, 1, 4).unbind(0)  # each [B, heads, N, D]
        if self.q_norm is not None:
            q, k = self.q_norm(q), self.k_norm(k)
        if rope is not None:
            q, k = rope.apply(q), rope.apply(k)
        out = attention(q, k, v)
        return self.proj(out.transpose(1, 2).reshape(batch, tokens, dim))


class Block(nn.Module):
    """Pre-norm transformer block: ``x + ls1(attn(norm1 x))``, then ``x + ls2(mlp(norm2 x))``."""

    def __init__(
        self,
        dim: int,
        num_heads: int,
        *,
        mlp_ratio: float = 4.0,
        qk_norm: bool = False,
        mask_k_bias: bool = False,
        layerscale: float | None = 1e-5,
        norm_eps: float = 1e-5,
    ) -> None:
        super().__init__()
        self.norm1 = nn.LayerNorm(dim, eps=norm_eps)
        self.attn = Attention(dim, num_heads, qk_norm=qk_norm, mask_k_bias=mask_k_bias)
        self.ls1 = LayerScale(dim, layerscale) if layerscale else nn.Identity()
        self.norm2 = nn.LayerNorm(dim, eps=norm_eps)
        self.mlp = Mlp(dim, int(dim * mlp_ratio))
        self.ls2 = LayerScale(dim, layerscale) if layerscale else nn.Identity()

    def forward(self, x: Tensor, rope: Rotary | None = None) -> Tensor:
        x = x + self.ls1(self.attn(self.norm1(x), rope))
        return x + self.ls2(self.mlp(self.norm2(x)))


def init_vit_weights(module: nn.Module) -> None:
    """Training-from-scratch init: truncated-normal (std 0.02) linear weights, zero biases, unit norms."""
    for m in module.modules():
        if isinstance(m, nn.Linear):
            nn.init.trunc_normal_(m.weight, std=0.02)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
            if isinstance(m, KMaskedBiasLinear) and m.bias is not None:
                m.reset_bias_mask()
        elif (isinstance(m, nn.LayerNorm) and m.elementwise_affine) or isinstance(m, LayerScale):
            m.reset_parameters()
