"""Pure metric functions: camera pair errors and AUC (the VGGT protocol), depth δ<1.25 and AbsRel.

Cameras are camera-from-world [R | t], OpenCV axes. Angles are degrees. Percentages are 0..100;
fractions are 0..1.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from stages.common.geometry import angle_between_deg, relative_pose, rotation_angle_deg

#: Error given to every pair that touches a frame the prediction lacks.
FAILED_PAIR_DEG = 180.0


@dataclass(frozen=True)
class CameraMetrics:
    """auc3/auc5/auc30, rra5/rta5 in percent; n_pairs = unordered frame pairs in the universe."""

    auc3: float
    auc5: float
    auc30: float
    rra5: float
    rta5: float
    n_pairs: int


@dataclass(frozen=True)
class DepthMetrics:
    """delta125 (%), absrel (mean |d - d*| / d*), valid_fraction (0..1) of all pixels of the evaluated
    frames where the prediction is valid; scale = the per-clip factor applied to the prediction; None
    where no pixel is valid in both."""

    delta125: float | None
    absrel: float | None
    valid_fraction: float | None
    scale: float | None
    n_pixels: int


def pair_errors(
    gt_cam_from_world: np.ndarray, pred_cam_from_world: np.ndarray, present: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Relative rotation and translation-direction errors over all unordered pairs i < j.

    gt_cam_from_world, pred_cam_from_world: (N, 3, 4), row k of both is the same frame. present: (N,) bool,
    False where the prediction lacks frame k (its row is ignored). For the pair (i, j) the relative pose is
    cam_j_from_cam_i = T_j T_i^-1; rotation error = angle(R_gt^T R_pred); translation error = angle between
    the relative translations, folded as min(e, 180 - e) (the sign ambiguity VGGT and PoseDiffusion allow);
    a pair with no GT baseline (pure rotation, below 1e-9 of the trajectory's scale) has translation error 0.
    Pairs touching a missing frame get 180 in both. Returns (P,), (P,) with P = N (N - 1) / 2, in the order
    of ``np.triu_indices(N, 1)``.
    """
    gt = np.asarray(gt_cam_from_world, dtype=np.float64)
    pred = np.asarray(pred_cam_from_world, dtype=np.float64)
    n = len(gt)
    if pred.shape != gt.shape or gt.shape[1:] != (3, 4):
        raise ValueError(f"camera arrays must both be (N, 3, 4), got {gt.shape} and {pred.shape}")
    present = np.ones(n, dtype=bool) if present is None else np.asarray(present, dtype=bool)
    pred = np.where(
        present[:, None, None], pred, np.eye(3, 4)
    )  # rows of absent frames: any valid pose, their pairs are set to 180° below
    i, j = np.triu_indices(n, 1)
    rel_gt = relative_pose(gt[i], gt[j])
    rel_pred = relative_pose(pred[i], pred[j])
    r_err = rotation_angle_deg(np.swapaxes(rel_gt[:, :, :3], 1, 2) @ rel_pred[:, :, :3])
    t_gt, t_pred = rel_gt[:, :, 3], rel_pred[:, :, 3]
    t_err = angle_between_deg(t_gt, t_pred)
    t_err = np.minimum(t_err, np.abs(180.0 - t_err))
    # A pair whose GT baseline is zero (a pure rotation) has no translation direction to compare: only
    # its rotation error counts. "Zero" is relative to the GT trajectory's scale, to absorb round-off.
    extent = _extent(gt[present] if present.any() else gt)
    t_err = np.where(np.linalg.norm(t_gt, axis=-1) <= 1e-9 * max(extent, 1e-12), 0.0, t_err)
    ok = present[i] & present[j]
    return np.where(ok, r_err, FAILED_PAIR_DEG), np.where(ok, t_err, FAILED_PAIR_DEG)


def _extent(cam_from_world: np.ndarray) -> float:
    """Length scale of a trajectory: the largest spread of camera centres, or their distance from the
    world origin when the camera does not move (then round-off in t is relative to that)."""
    r, t = cam_from_world[:, :, :3], cam_from_world[:, :, 3]
    centres = -np.einsum("nji,nj->ni", r, t)
    if not len(centres):
        return 0.0
    return float(max(np.ptp(centres, axis=0).max(), np.linalg.norm(centres, axis=1).max()))


def auc(pair_max_errors: np.ndarray, max_threshold: int) -> float:
    """VGGT's ``calculate_auc_np``, in percent: histogram of pair errors (degrees) in 1° bins on
    [0, max_threshold], normalised by the number of pairs, cumulative sum, mean, x100."""
    err = np.asarray(pair_max_errors, dtype=np.float64)
    if err.size == 0:
        raise ValueError("AUC of zero pairs is undefined")
    hist, _ = np.histogram(err, bins=np.arange(max_threshold + 1))
    return float(np.mean(np.cumsum(hist / err.size)) * 100.0)


def camera_metrics(
    gt_cam_from_world: np.ndarray, pred_cam_from_world: np.ndarray, present: np.ndarray | None = None
) -> CameraMetrics | None:
    """AUC@3/5/30 of max(rotation, translation) pair errors, RRA@5 and RTA@5; None for fewer than 2 frames.
    Arguments as in :func:`pair_errors`."""
    if len(gt_cam_from_world) < 2:
        return None
    r_err, t_err = pair_errors(gt_cam_from_world, pred_cam_from_world, present)
    worst = np.maximum(r_err, t_err)
    return CameraMetrics(
        auc3=auc(worst, 3),
        auc5=auc(worst, 5),
        auc30=auc(worst, 30),
        rra5=float(np.mean(r_err < 5.0) * 100.0),
        rta5=float(np.mean(t_err < 5.0) * 100.0),
        n_pairs=int(worst.size),
    )


def focal_error_pct(
    gt_intrinsics: np.ndarray,
    gt_sizes: Sequence[tuple[int, int]],
    pred_intrinsics: np.ndarray,
    pred_sizes: Sequence[tuple[int, int]],
) -> float | None:
    """Median over frames of the focal length's relative error, percent: per frame the mean over x and y
    of |(f_pred / size_pred) / (f_gt / size_gt) - 1| (focal lengths in units of the image's width and
    height, so that a prediction at another resolution compares). Intrinsics (N, 3, 3) in pixels, sizes
    (N,) of (width, height); row k of all four is the same frame. None for no frame."""
    if len(gt_intrinsics) == 0:
        return None
    g = np.asarray(gt_intrinsics, dtype=np.float64)
    p = np.asarray(pred_intrinsics, dtype=np.float64)
    gs = np.asarray(gt_sizes, dtype=np.float64).reshape(-1, 2)
    ps = np.asarray(pred_sizes, dtype=np.float64).reshape(-1, 2)
    if not (len(g) == len(p) == len(gs) == len(ps)):
        raise ValueError(f"{len(g)} GT and {len(p)} predicted frames, {len(gs)} and {len(ps)} sizes")
    fx = (p[:, 0, 0] / ps[:, 0]) / (g[:, 0, 0] / gs[:, 0])
    fy = (p[:, 1, 1] / ps[:, 1]) / (g[:, 1, 1] / gs[:, 1])
    return float(np.median((np.abs(fx - 1.0) + np.abs(fy - 1.0)) / 2.0) * 100.0)


def depth_metrics(
    pred: Sequence[np.ndarray],
    gt: Sequence[np.ndarray],
    pred_masks: Sequence[np.ndarray | None] | None = None,
    gt_masks: Sequence[np.ndarray | None] | None = None,
) -> DepthMetrics:
    """δ<1.25 and AbsRel after one median scale alignment over all frames of a clip.

    pred, gt: per frame (H, W) z-depth of the same resolution (resize the prediction first), 0 or
    non-finite = invalid. pred_masks / gt_masks: optional per-frame (H, W) bool, False = invalid.
    A pixel counts where the prediction is valid (depth > 0, finite, mask) and the GT is (> 0, finite, mask).
    s = median(gt) / median(pred) over those pixels of all frames; δ = share with
    max(s·p / g, g / (s·p)) < 1.25 (%); AbsRel = mean |s·p - g| / g.
    """
    if len(pred) != len(gt):
        raise ValueError(f"{len(pred)} predicted depth maps for {len(gt)} GT maps")
    p_all, g_all, n_valid_pred, n_total = [], [], 0, 0
    for k, (p, g) in enumerate(zip(pred, gt, strict=True)):
        p = np.asarray(p, dtype=np.float64)
        g = np.asarray(g, dtype=np.float64)
        if p.shape != g.shape:
            raise ValueError(f"frame {k}: predicted depth {p.shape} vs GT {g.shape}")
        pv = np.isfinite(p) & (p > 0)
        if pred_masks is not None and pred_masks[k] is not None:
            pv &= np.asarray(pred_masks[k], dtype=bool)
        gv = np.isfinite(g) & (g > 0)
        if gt_masks is not None and gt_masks[k] is not None:
            gv &= np.asarray(gt_masks[k], dtype=bool)
        both = pv & gv
        n_valid_pred += int(pv.sum())
        n_total += p.size
        p_all.append(p[both])
        g_all.append(g[both])
    valid_fraction = n_valid_pred / n_total if n_total else None
    pv_all = np.concatenate(p_all) if p_all else np.zeros(0)
    gv_all = np.concatenate(g_all) if g_all else np.zeros(0)
    if pv_all.size == 0:
        return DepthMetrics(None, None, valid_fraction, None, 0)
    s = float(np.median(gv_all) / np.median(pv_all))
    aligned = s * pv_all
    ratio = np.maximum(aligned / gv_all, gv_all / aligned)
    return DepthMetrics(
        delta125=float(np.mean(ratio < 1.25) * 100.0),
        absrel=float(np.mean(np.abs(aligned - gv_all) / gv_all)),
        valid_fraction=valid_fraction,
        scale=s,
        n_pixels=int(pv_all.size),
    )
