"""Frame reordering and 90° rotations of a sample, and undoing them on the model's outputs.

Images are ``[S, 3, H, W]``; a view rotates every frame by ``k`` quarter turns (``torch.rot90`` over H, W:
counter-clockwise on screen) and reorders the frames by ``perm`` (view frame ``i`` is original frame
``perm[i]``). Rotating an image by a quarter turn is rotating its camera about the optical axis:
``x' = y, y' = -x`` in camera coordinates, so camera-from-world matrices become ``Rz @ E``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor


def quarter_turn(k: int, dtype: torch.dtype = torch.float32, device: torch.device | None = None) -> Tensor:
    """The 3x3 camera-coordinate rotation of an image rotated by ``k`` counter-clockwise quarter turns."""
    one = torch.tensor([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]], dtype=dtype, device=device)
    return torch.linalg.matrix_power(one, k % 4)


@dataclass(frozen=True)
class View:
    """One augmented view of a sample."""

    perm: Tensor
    """``[S]`` long: view frame i is original frame ``perm[i]``."""
    k: int
    """Quarter turns applied to every frame."""

    @property
    def inverse(self) -> Tensor:
        return torch.argsort(self.perm)

    def apply(self, images: Tensor) -> Tensor:
        """``[S, 3, H, W]`` -> the view's frames (rotated, reordered)."""
        return torch.rot90(images[self.perm], self.k, dims=(-2, -1))

    def restore_maps(self, maps: Tensor) -> Tensor:
        """Per-frame maps ``[S, H', W', ...]`` of the view -> original order and orientation ``[S, H, W, ...]``."""
        return torch.rot90(maps, -self.k, dims=(1, 2))[self.inverse]

    def restore_tokens(self, tokens: Tensor, grid: tuple[int, int], start: int) -> Tensor:
        """Tokens ``[S, start + h'*w', C]`` of the view -> original order, patches on the original ``h x w`` grid."""
        s, _, c = tokens.shape
        hv, wv = (grid[1], grid[0]) if self.k % 2 else grid
        patches = tokens[:, start:].reshape(s, hv, wv, c)
        patches = torch.rot90(patches, -self.k, dims=(1, 2)).reshape(s, grid[0] * grid[1], c)
        return torch.cat([tokens[:, :start], patches], dim=1)[self.inverse]

    def restore_cameras(self, extrinsics: Tensor) -> Tensor:
        """Camera-from-world ``[S, 3, 4]`` of the view -> original order, the rotation about the axis undone."""
        rz = quarter_turn(self.k, extrinsics.dtype, extrinsics.device)
        return (rz.T @ extrinsics)[self.inverse]

    def restore_fov(self, fov: Tensor) -> Tensor:
        """``[S, 2]`` (fov_h, fov_w) of the view -> original order, swapped back after an odd number of turns."""
        return (fov.flip(-1) if self.k % 2 else fov)[self.inverse]


def relative_cameras(extrinsics: Tensor) -> Tensor:
    """``[S, 3, 4]`` -> each camera relative to frame 0, translations divided by their mean norm (scale-free)."""
    rot0, t0 = extrinsics[:1, :, :3], extrinsics[:1, :, 3:]
    rot = extrinsics[:, :, :3] @ rot0.transpose(-1, -2)
    t = extrinsics[:, :, 3:] - rot @ t0
    scale = t.norm(dim=(-2, -1)).mean().clamp(min=1e-6)
    return torch.cat([rot, t / scale], dim=-1)
