"""VGGT-Ω camera head: a small transformer over every frame's camera + register tokens, then an MLP on each
camera token to the 9-d encoding ``[t (3), q XYZW (4), fov_h, fov_w]`` (camera-from-world, OpenCV axes,
FoVs in radians). One pass, no iterative refinement.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import Tensor, nn

from annotate.trainer.model.layers import Block


class CameraHead(nn.Module):
    """Keys ``token_norm``, ``trunk.N``, ``trunk_norm``, ``camera_branch.{0,2}`` of the released checkpoint."""

    def __init__(self, dim_in: int, depth: int = 4, num_heads: int = 16, fov_offset: float = 0.01) -> None:
        super().__init__()
        self.fov_offset = fov_offset
        self.token_norm = nn.LayerNorm(dim_in, eps=1e-5)
        self.trunk = nn.ModuleList(Block(dim_in, num_heads, mask_k_bias=True, layerscale=1e-5) for _ in range(depth))
        self.trunk_norm = nn.LayerNorm(dim_in, eps=1e-5)
        self.camera_branch = nn.Sequential(nn.Linear(dim_in, dim_in // 2), nn.GELU(), nn.Linear(dim_in // 2, 9))

    def forward(self, tokens: Sequence[Tensor | None], patch_start: int) -> Tensor:
        """Last-layer tokens ``[B, S, P, dim_in]`` -> ``[B, S, 9]``; FoV = relu(x) + ``fov_offset``."""
        last = tokens[-1]
        if last is None:
            raise ValueError("the camera head needs the aggregator's last layer")
        b, s = last.shape[:2]
        x = self.token_norm(last[:, :, :patch_start].float()).reshape(b, s * patch_start, -1)
        for block in self.trunk:
            x = block(x)
        pose = self.camera_branch(self.trunk_norm(x.reshape(b, s, patch_start, -1)[:, :, 0]))
        return torch.cat([pose[..., :7], F.relu(pose[..., 7:]) + self.fov_offset], dim=-1)
