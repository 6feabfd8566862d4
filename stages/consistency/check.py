"""Multi-view depth consistency (the VGGT-Ω paper's "Multi-view consistency" filter).

For a frame ``i`` and a neighbour ``j``, every pixel ``p`` with depth is unprojected to the world,
projected into ``j`` (pixel ``q``, depth ``z_ij``) and compared with ``j``'s depth at the nearest pixel
``round(q)``: the neighbour *agrees* when the relative depth difference ``|z_ij - D_j| / D_j`` is at most
``rel_depth_tol`` and the forward-backward reprojection distance (``round(q)`` lifted with ``D_j`` and
projected back into ``i``, compared with ``p``) is at most ``reproj_tol`` pixels. A pixel is valid when at
least ``min_agree`` neighbours agree. Pixels flagged as movable objects are never valid and never vouch
for another frame's pixel.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stages.common.geometry import camera_centers


@dataclass(frozen=True)
class ConsistencyOptions:
    """Thresholds of the check."""

    rel_depth_tol: float = 0.01  #: largest relative depth difference |z_ij - D_j| / D_j
    reproj_tol: float = 2.0  #: largest forward-backward reprojection distance, pixels
    min_agree: int = 2  #: neighbours that must agree for a valid pixel (capped at the neighbours available)
    num_neighbours: int = 8  #: neighbours per frame, nearest camera centres first (0 = all other frames)


def neighbours_by_distance(cam_from_worlds: np.ndarray, k: int) -> list[list[int]]:
    """Per frame the ``k`` frames with the nearest camera centres (all others when ``k`` <= 0)."""
    centres = camera_centers(cam_from_worlds)
    dist = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    n = len(centres)
    out = []
    for i in range(n):
        order = [int(j) for j in np.argsort(dist[i], kind="stable") if j != i]
        out.append(order if k <= 0 else order[:k])
    return out


def agreement(
    depth_i: np.ndarray,
    k_i: np.ndarray,
    cam_i: np.ndarray,
    depth_j: np.ndarray,
    k_j: np.ndarray,
    cam_j: np.ndarray,
    opts: ConsistencyOptions,
) -> np.ndarray:
    """(H, W) bool: where frame ``j`` (depth (H_j, W_j), 0 = none) agrees with frame ``i``'s depth (H, W).

    Cameras are (3, 4) camera-from-world, OpenCV axes; intrinsics (3, 3) pixels, centres at integers.
    """
    h, w = depth_i.shape
    hj, wj = depth_j.shape
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    d = depth_i.astype(np.float64)
    has = d > 0
    ki_inv = np.linalg.inv(k_i)
    pc_i = np.stack([u, v, np.ones_like(u)], -1) @ ki_inv.T * d[..., None]
    r_i, t_i, r_j, t_j = cam_i[:, :3], cam_i[:, 3], cam_j[:, :3], cam_j[:, 3]
    # camera j from camera i: R = R_j R_i^T, t = t_j - R t_i
    r_ji = r_j @ r_i.T
    t_ji = t_j - r_ji @ t_i
    pc_j = pc_i @ r_ji.T + t_ji
    z = pc_j[..., 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        q = pc_j[..., :2] / z[..., None] @ k_j[:2, :2].T + k_j[:2, 2]
    qi = np.rint(np.nan_to_num(q, nan=-1.0, posinf=-1.0, neginf=-1.0)).astype(np.int64)
    inside = has & (z > 0) & (qi[..., 0] >= 0) & (qi[..., 0] < wj) & (qi[..., 1] >= 0) & (qi[..., 1] < hj)
    qx = np.where(inside, qi[..., 0], 0)
    qy = np.where(inside, qi[..., 1], 0)
    dj = depth_j[qy, qx].astype(np.float64)
    inside &= dj > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(z - dj) / dj
    # lift j's pixel with j's depth and project it back into i
    kj_inv = np.linalg.inv(k_j)
    back_j = np.stack([qx, qy, np.ones_like(qx)], -1).astype(np.float64) @ kj_inv.T * dj[..., None]
    back_i = (back_j - t_ji) @ r_ji  # R^T (x - t)
    with np.errstate(divide="ignore", invalid="ignore"):
        p_back = back_i[..., :2] / back_i[..., 2:] @ k_i[:2, :2].T + k_i[:2, 2]
    err = np.hypot(p_back[..., 0] - u, p_back[..., 1] - v)
    return inside & (back_i[..., 2] > 0) & (rel <= opts.rel_depth_tol) & (err <= opts.reproj_tol)


def consistency_masks(
    depths: np.ndarray,
    intrinsics: np.ndarray,
    cam_from_worlds: np.ndarray,
    opts: ConsistencyOptions,
    excluded: np.ndarray | None = None,
    neighbours: list[list[int]] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Valid-pixel masks (N, H, W) bool and agreeing-neighbour counts (N, H, W) int32.

    depths: (N, H, W) z-depth, 0 = none. excluded: (N, H, W) bool, True on movable objects (never
    valid, never support), or None. neighbours: per frame the frames to compare with (default
    :func:`neighbours_by_distance` with ``opts.num_neighbours``). With fewer neighbours than
    ``min_agree``, all of them must agree.
    """
    depths = np.asarray(depths, dtype=np.float32)
    if excluded is not None:
        depths = np.where(excluded, 0, depths).astype(np.float32)
    n = len(depths)
    if neighbours is None:
        neighbours = neighbours_by_distance(cam_from_worlds, opts.num_neighbours)
    counts = np.zeros(depths.shape, dtype=np.int32)
    valid = np.zeros(depths.shape, dtype=bool)
    for i in range(n):
        for j in neighbours[i]:
            counts[i] += agreement(
                depths[i], intrinsics[i], cam_from_worlds[i], depths[j], intrinsics[j], cam_from_worlds[j], opts
            )
        need = min(opts.min_agree, len(neighbours[i]))
        valid[i] = (counts[i] >= need) & (depths[i] > 0) if need > 0 else np.zeros_like(valid[i])
    return valid, counts
