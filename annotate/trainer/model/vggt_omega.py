"""VGGT-Ω: aggregator, camera head and dense head, with the paper's presets and the released checkpoint format.

``VGGTOmega(cfg)(images)`` takes ``[S, 3, H, W]`` or ``[B, S, 3, H, W]`` RGB in [0, 1] (H, W multiples of
16) and returns ``pose_enc`` ``[B, S, 9]``, ``depth`` ``[B, S, H, W, 1]``, ``depth_conf`` ``[B, S, H, W]`` and
``camera_and_register_tokens`` ``[B, S, 1 + R, 2C]``; ``return_tokens=True`` adds the per-layer list
``tokens``. Cameras are camera-from-world in OpenCV axes; world = frame 0's camera (training convention).
On CUDA the aggregator runs under bf16 autocast and the heads in float32, as upstream does.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch
from torch import Tensor, nn

from annotate.trainer.model.aggregator import Aggregator
from annotate.trainer.model.camera_head import CameraHead
from annotate.trainer.model.checkpoint import read_state_dict, strict_load, to_release_keys
from annotate.trainer.model.dense_head import DenseHead
from annotate.trainer.model.encoder import EncoderConfig

RELEASED_REGISTER_LAYERS = (2, 6, 9, 14, 20)
"""Register-attention layers of the released 24-block model (5 of 24)."""


def default_register_layers(depth: int) -> tuple[int, ...]:
    """The released layers at 24 blocks (the released checkpoint's); elsewhere the paper's 25 %, spread evenly."""
    if depth == 24:
        return RELEASED_REGISTER_LAYERS
    n = max(1, round(depth / 4))
    return tuple(sorted({int((k + 0.5) * depth / n) for k in range(n)}))


def default_cached_layers(depth: int) -> tuple[int, ...]:
    """Layers the dense head taps, ``(4, 11, 17, 23)`` at 24 blocks, the same fractions of depth elsewhere."""
    return tuple(sorted({max(0, round(depth * f) - 1) for f in (5 / 24, 12 / 24, 18 / 24, 1.0)}))


@dataclass(frozen=True)
class OmegaConfig:
    """Sizes and switches of a VGGT-Ω model. ``None`` layer lists take the defaults for ``depth``."""

    embed_dim: int = 1024
    """Token width C of the aggregator (and the encoder)."""
    depth: int = 24
    """Alternating-attention blocks (each one frame and one inter-frame layer)."""
    num_heads: int = 16
    """Attention heads of the aggregator's blocks."""
    mlp_ratio: float = 4.0
    """MLP hidden width as a multiple of C."""
    num_register_tokens: int = 16
    """Registers (scene tokens) per frame, beside its camera token."""
    register_layers: tuple[int, ...] | None = None
    """Inter-frame layers that use register attention; () = all global attention."""
    cached_layers: tuple[int, ...] | None = None
    """Aggregator layers whose outputs the dense head reads (the last layer feeds the camera head)."""
    encoder: EncoderConfig = field(default_factory=EncoderConfig)
    """The DINOv3-layout image encoder."""
    camera_head_depth: int = 4
    """Transformer blocks of the camera head."""
    camera_head_heads: int = 16
    """Attention heads of the camera head."""
    fov_offset: float = 0.01
    """Added to relu(FoV) in radians; 0.01 as released, 0 as the paper's plain ReLU."""
    dense_features: int = 256
    """Channels of the DPT fusion."""
    dense_out_channels: tuple[int, int, int, int] = (256, 512, 1024, 1024)
    """Projection channels of the four tapped layers."""
    dense_mlp_hidden: int = 0
    """0: one per-pixel linear map before the pixel shuffle (released); > 0: a two-layer MLP of that width."""
    checkpointing: bool = False
    """Activation checkpointing of each aggregator layer during training."""

    def __post_init__(self) -> None:
        if self.register_layers is None:
            object.__setattr__(self, "register_layers", default_register_layers(self.depth))
        if self.cached_layers is None:
            object.__setattr__(self, "cached_layers", default_cached_layers(self.depth))
        object.__setattr__(self, "register_layers", tuple(sorted(set(self.register_layers))))
        object.__setattr__(self, "cached_layers", tuple(sorted(set(self.cached_layers))))
        if len(self.cached_layers) != 4 or self.cached_layers[-1] != self.depth - 1:
            raise ValueError(
                f"cached_layers needs 4 layers ending with the last ({self.depth - 1}): {self.cached_layers}"
            )

    @property
    def patch_size(self) -> int:
        return self.encoder.patch_size

    def with_register_layers(self, layers: tuple[int, ...] | str) -> OmegaConfig:
        """A copy with ``layers`` register-attention layers; ``"all"`` = every layer, ``"none"`` = none."""
        if layers == "all":
            layers = tuple(range(self.depth))
        elif layers == "none":
            layers = ()
        return dataclasses.replace(self, register_layers=tuple(layers))


def _preset(embed: int, depth: int, encoder: EncoderConfig, **kw: Any) -> OmegaConfig:
    return OmegaConfig(embed_dim=embed, depth=depth, num_heads=embed // 64, encoder=encoder, **kw)


# The paper's variants (200M / 500M / 1B / 10B: 12/12/24/16 blocks, widths 384/768/1024/4096) with the DINOv3
# encoder of each width (ViT-S/16, ViT-B/16, ViT-L/16, ViT-7B/16), and a few-M-parameter model for CPU tests.
PRESETS: dict[str, OmegaConfig] = {
    "tiny": OmegaConfig(
        embed_dim=128,
        depth=4,
        num_heads=2,
        encoder=EncoderConfig(embed_dim=128, depth=2, num_heads=2),
        camera_head_depth=2,
        camera_head_heads=4,
        dense_features=32,
        dense_out_channels=(32, 64, 128, 128),
    ),
    "200m": _preset(384, 12, EncoderConfig(embed_dim=384, depth=12, num_heads=6)),
    "500m": _preset(768, 12, EncoderConfig(embed_dim=768, depth=12, num_heads=12)),
    "1b": OmegaConfig(),
    "10b": _preset(4096, 16, EncoderConfig(embed_dim=4096, depth=40, num_heads=32, ffn_ratio=3.0)),
}


def preset(name: str, **overrides: Any) -> OmegaConfig:
    """A preset config, with field overrides (e.g. ``register_layers=()``)."""
    if name not in PRESETS:
        raise ValueError(f"unknown VGGT-Ω preset {name!r}; choose one of {', '.join(PRESETS)}")
    return dataclasses.replace(PRESETS[name], **overrides)


def build_aggregator(cfg: OmegaConfig) -> Aggregator:
    """The aggregator of ``cfg`` (encoder included)."""
    return Aggregator(
        embed_dim=cfg.embed_dim,
        depth=cfg.depth,
        num_heads=cfg.num_heads,
        mlp_ratio=cfg.mlp_ratio,
        num_register_tokens=cfg.num_register_tokens,
        register_layers=cfg.register_layers,
        cached_layers=cfg.cached_layers,
        encoder=cfg.encoder,
        checkpointing=cfg.checkpointing,
    )


class VGGTOmega(nn.Module):
    """The VGGT-Ω model; ``state_dict()`` keys follow the released checkpoint."""

    def __init__(self, cfg: OmegaConfig | None = None) -> None:
        super().__init__()
        self.cfg = cfg = cfg or OmegaConfig()
        self.aggregator = build_aggregator(cfg)
        dim = 2 * cfg.embed_dim
        self.camera_head = CameraHead(dim, cfg.camera_head_depth, cfg.camera_head_heads, cfg.fov_offset)
        self.dense_head = DenseHead(
            dim, cfg.patch_size, cfg.dense_features, cfg.dense_out_channels, cfg.cached_layers, cfg.dense_mlp_hidden
        )

    def forward(
        self, images: Tensor, *, patch_masks: Tensor | None = None, return_tokens: bool = False
    ) -> dict[str, Any]:
        """See the module docstring; ``patch_masks`` ``[B*S, h*w]`` bool replaces those patches by the mask token."""
        if images.dim() == 4:
            images = images[None]
        if images.dim() != 5:
            raise ValueError(f"expected frames [S, 3, H, W] or [B, S, 3, H, W], got {tuple(images.shape)}")
        use_amp = images.is_cuda
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=use_amp):
            tokens = self.aggregator(images, patch_masks)
        with torch.autocast("cuda", enabled=False):
            pose = self.camera_head(tokens, self.aggregator.patch_start)
            depth, conf = self.dense_head(tokens, images, self.aggregator.patch_start)
        out: dict[str, Any] = {
            "pose_enc": pose,
            "depth": depth,
            "depth_conf": conf,
            "camera_and_register_tokens": tokens[-1][:, :, : self.aggregator.patch_start].float(),
        }
        if return_tokens:
            out["tokens"] = tokens
            out["patch_start"] = self.aggregator.patch_start
        return out

    def cameras(self, images: Tensor) -> Tensor:
        """Only the cameras: the 9-d encodings ``[B, S, 9]`` of ``forward``'s ``pose_enc``, without the dense head."""
        if images.dim() == 4:
            images = images[None]
        with torch.autocast("cuda", dtype=torch.bfloat16, enabled=images.is_cuda):
            tokens = self.aggregator(images)
        with torch.autocast("cuda", enabled=False):
            return self.camera_head(tokens, self.aggregator.patch_start)

    def load_weights(self, path: str | Path) -> None:
        """Load a local checkpoint (released ``vggt_omega_*.pt``, pre-release key names, or ``.safetensors``)."""
        strict_load(self, to_release_keys(read_state_dict(path)), source=str(path))
