"""The 9-d camera encoding of VGGT and VGGT-Ω and its decoding to matrices.

Encoding ``[..., 9]``: translation ``t`` (3), quaternion XYZW (scalar last, 4, need not be unit), vertical
FoV ``fov_h`` and horizontal FoV ``fov_w`` (radians). Extrinsics ``[..., 3, 4]`` are camera-from-world
``[R | t]`` in OpenCV axes (x right, y down, z forward). Intrinsics ``[..., 3, 3]`` are pixels of an
``H x W`` image with the principal point at the image centre ``(W/2, H/2)``: pixel centres at +0.5.
"""

from __future__ import annotations

import torch
from torch import Tensor


def quat_to_mat(q: Tensor) -> Tensor:
    """XYZW quaternions ``[..., 4]`` (normalised here) to rotation matrices ``[..., 3, 3]``."""
    x, y, z, w = torch.unbind(q, -1)
    s = 2.0 / (q * q).sum(-1)
    m = torch.stack(
        [
            1 - s * (y * y + z * z), s * (x * y - z * w), s * (x * z + y * w),
            s * (x * y + z * w), 1 - s * (x * x + z * z), s * (y * z - x * w),
            s * (x * z - y * w), s * (y * z + x * w), 1 - s * (x * x + y * y),
        ],
        dim=-1,
    )  # fmt: skip
    return m.reshape((*q.shape[:-1], 3, 3))


def mat_to_quat(m: Tensor) -> Tensor:
    """Rotation matrices ``[..., 3, 3]`` to unit XYZW quaternions ``[..., 4]`` with w >= 0."""
    flat = m.reshape((*m.shape[:-2], 9))
    m00, m01, m02, m10, m11, m12, m20, m21, m22 = torch.unbind(flat, -1)
    # Four candidate solutions; each is accurate where its pivot (4 x one squared component) is large.
    q_abs = torch.sqrt(
        torch.clamp(
            torch.stack([1 + m00 - m11 - m22, 1 - m00 + m11 - m22, 1 - m00 - m11 + m22, 1 + m00 + m11 + m22], dim=-1),
            min=0,
        )
    )
    candidates = torch.stack(
        [
            torch.stack([q_abs[..., 0] ** 2, m10 + m01, m02 + m20, m21 - m12], dim=-1),
            torch.stack([m10 + m01, q_abs[..., 1] ** 2, m12 + m21, m02 - m20], dim=-1),
            torch.stack([m20 + m02, m21 + m12, q_abs[..., 2] ** 2, m10 - m01], dim=-1),
            torch.stack([m21 - m12, m02 - m20, m10 - m01, q_abs[..., 3] ** 2], dim=-1),
        ],
        dim=-2,
    )  # [..., 4 candidates, XYZW]
    candidates = candidates / (2.0 * q_abs[..., None].clamp(min=0.1))
    best = q_abs.argmax(dim=-1)
    q = torch.gather(candidates, -2, best[..., None, None].expand((*best.shape, 1, 4))).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., 3:] < 0, -q, q)


def decode(encoding: Tensor, image_hw: tuple[int, int]) -> tuple[Tensor, Tensor]:
    """``[..., 9]`` -> (extrinsics ``[..., 3, 4]``, intrinsics ``[..., 3, 3]``) for an ``H x W`` image."""
    h, w = image_hw
    rot = quat_to_mat(encoding[..., 3:7])
    extrinsics = torch.cat([rot, encoding[..., :3, None]], dim=-1)
    fy = (h / 2.0) / torch.tan(encoding[..., 7] / 2.0)
    fx = (w / 2.0) / torch.tan(encoding[..., 8] / 2.0)
    intrinsics = torch.zeros((*encoding.shape[:-1], 3, 3), dtype=encoding.dtype, device=encoding.device)
    intrinsics[..., 0, 0], intrinsics[..., 1, 1] = fx, fy
    intrinsics[..., 0, 2], intrinsics[..., 1, 2], intrinsics[..., 2, 2] = w / 2.0, h / 2.0, 1.0
    return extrinsics, intrinsics


def encode(extrinsics: Tensor, intrinsics: Tensor, image_hw: tuple[int, int]) -> Tensor:
    """Camera-from-world ``[..., 3, 4]`` and pixel intrinsics ``[..., 3, 3]`` of an ``H x W`` image -> ``[..., 9]``."""
    h, w = image_hw
    quat = mat_to_quat(extrinsics[..., :3, :3])
    fov_h = 2 * torch.atan((h / 2.0) / intrinsics[..., 1, 1])
    fov_w = 2 * torch.atan((w / 2.0) / intrinsics[..., 0, 0])
    return torch.cat([extrinsics[..., :3, 3], quat, fov_h[..., None], fov_w[..., None]], dim=-1)
