"""A VGGT-style counterpart of a VGGT-Ω config, for cost comparisons: the same encoder, width and depth, but
global attention in every inter-frame layer and the original VGGT's full-resolution DPT heads for depth and
for points. Same input and camera head as ``VGGTOmega``.
"""

from __future__ import annotations

from typing import Any

from torch import Tensor, nn

from annotate.trainer.model.camera_head import CameraHead
from annotate.trainer.model.dpt_head import DPTHead
from annotate.trainer.model.vggt_omega import OmegaConfig, build_aggregator


class VGGTStyle(nn.Module):
    """All-global aggregator + camera head + DPT depth head (exp) + DPT point head (inv_log), full resolution."""

    def __init__(self, cfg: OmegaConfig) -> None:
        super().__init__()
        cfg = cfg.with_register_layers("none")
        self.aggregator = build_aggregator(cfg)
        dim, patch = 2 * cfg.embed_dim, cfg.patch_size
        heads: dict[str, Any] = {"features": cfg.dense_features, "out_channels": cfg.dense_out_channels}
        self.camera_head = CameraHead(dim, cfg.camera_head_depth, cfg.camera_head_heads, cfg.fov_offset)
        self.depth_head = DPTHead(dim, patch, 2, "exp", layers=cfg.cached_layers, **heads)
        self.point_head = DPTHead(dim, patch, 4, "inv_log", layers=cfg.cached_layers, **heads)

    def forward(self, images: Tensor) -> dict[str, Tensor]:
        if images.dim() == 4:
            images = images[None]
        tokens = self.aggregator(images)
        start = self.aggregator.patch_start
        depth, depth_conf = self.depth_head(tokens, images, start)
        points, points_conf = self.point_head(tokens, images, start)
        return {
            "pose_enc": self.camera_head(tokens, start),
            "depth": depth,
            "depth_conf": depth_conf,
            "world_points": points,
            "world_points_conf": points_conf,
        }
