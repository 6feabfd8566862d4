"""Robust final refinement of a mapped model: drop outlying observations, then bundle-adjust with a robust loss.

COLMAP's mappers keep every observation within 4 px of its point (``filter_max_reproj_error``) and their
global bundle adjustments use a squared loss. On sharp frames whose good matches sit within 0.1-0.2 px, the
few wrong ones left at 1-4 px pull the solution (translation directions and the focal length first).

The scale comes from the model itself: ``s`` is the median reprojection error (pixels) of its observations
(of at most ``scale_points`` evenly spaced points). Each round drops the observations beyond
``filter_factor * s`` (clamped to ``[min_filter_px, max_filter_px]``) and runs a global bundle adjustment
with a Cauchy loss of scale ``loss_factor * s``. A point left with fewer than two observations is deleted,
and a frame the filter leaves with fewer than ``min_frame_observations`` and under half of what it had is
deregistered: it counts against the registration check rather than keeping a pose that nothing holds.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pycolmap


@dataclass(frozen=True)
class RefineParams:
    """See the module doc. ``rounds = 0`` turns the refinement off. ``refine_intrinsics``: the focal length
    and distortion are free (false with known intrinsics); ``refine_principal_point`` likewise.
    ``function_tolerance``: Ceres stops when a step lowers the cost by less than this share (1e-4: about half
    the time of 1e-5 at the same solution, docs/benchmarks.md). ``num_threads``: Ceres threads of the
    adjustments. Ceres's own default uses every core of the machine, and above 50,000 residuals several
    threads sum the reduced camera system in a varying order, so that two runs differ in the last bits; one
    thread is bit-reproducible."""

    rounds: int = 2
    filter_factor: float = 6.0
    loss_factor: float = 3.0
    min_filter_px: float = 0.5
    max_filter_px: float = 4.0
    min_loss_px: float = 0.05
    min_frame_observations: int = 15
    function_tolerance: float = 1e-4
    max_iterations: int = 50
    scale_points: int = 1000
    refine_intrinsics: bool = True
    refine_principal_point: bool = False
    num_threads: int = 1


@dataclass(frozen=True)
class RefineReport:
    """``n_observations`` before the first round and ``scale_px``, their median reprojection error;
    ``n_dropped`` observations over all rounds; ``n_deregistered`` frames; ``median_error_px`` after the last
    round."""

    n_observations: int
    scale_px: float
    n_dropped: int
    n_deregistered: int
    median_error_px: float


def observation_residuals(
    rec: pycolmap.Reconstruction, point_ids: Sequence[int] | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every observation of the 3D points ``point_ids`` (default: all): (N,) point ids, (N,) image ids, (N,)
    keypoint indices and (N,) reprojection errors in pixels (1e3 for a point behind its camera). All points
    are read frame by frame (half the time of walking 50,000 track elements); a subset point by point."""
    if point_ids is None:
        return _residuals_by_image(rec)
    pids: list[int] = []
    iids: list[int] = []
    kidx: list[int] = []
    points = rec.points3D
    for pid in point_ids:
        for el in points[pid].track.elements:
            pids.append(pid)
            iids.append(el.image_id)
            kidx.append(el.point2D_idx)
    pid_a = np.asarray(pids, dtype=np.int64)
    iid_a = np.asarray(iids, dtype=np.int64)
    k_a = np.asarray(kidx, dtype=np.int64)
    xy = np.zeros((len(pid_a), 2))
    for iid in np.unique(iid_a):
        sel = np.flatnonzero(iid_a == iid)
        points2d = rec.images[int(iid)].points2D
        xy[sel] = [points2d[int(k)].xy for k in k_a[sel]]
    xyz = np.array([points[int(q)].xyz for q in pid_a]).reshape(-1, 3)
    return pid_a, iid_a, k_a, _errors(rec, iid_a, xy, xyz)


def _residuals_by_image(rec: pycolmap.Reconstruction) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    points = rec.points3D
    ids = np.fromiter(points.keys(), dtype=np.int64, count=len(points))
    coords = np.array([p.xyz for p in points.values()], dtype=np.float64).reshape(-1, 3)
    order = np.argsort(ids)
    pids, iids, kidx, xys = [], [], [], []
    for iid in rec.reg_image_ids():
        image = rec.images[iid]
        idx = np.asarray(image.get_observation_point2D_idxs(), dtype=np.int64)
        obs = image.get_observation_points2D()  # the same order as the indices
        pids.append(np.fromiter((q.point3D_id for q in obs), dtype=np.int64, count=len(idx)))
        xys.append(np.array([q.xy for q in obs], dtype=np.float64).reshape(-1, 2))
        iids.append(np.full(len(idx), iid, dtype=np.int64))
        kidx.append(idx)
    if not pids:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty, empty, np.zeros(0)
    pid_a, iid_a, k_a, xy = np.concatenate(pids), np.concatenate(iids), np.concatenate(kidx), np.concatenate(xys)
    xyz = coords[order[np.searchsorted(ids, pid_a, sorter=order)]]
    return pid_a, iid_a, k_a, _errors(rec, iid_a, xy, xyz)


def _errors(rec: pycolmap.Reconstruction, iid: np.ndarray, xy: np.ndarray, xyz: np.ndarray) -> np.ndarray:
    """(N,) distances, pixels, between observations ``xy`` (N, 2) in images ``iid`` (N,) and the projections
    of their points ``xyz`` (N, 3); 1e3 for a point behind its camera."""
    err = np.full(len(iid), 1e3)
    for image_id in np.unique(iid):
        sel = np.flatnonzero(iid == image_id)
        image = rec.images[int(image_id)]
        cam = rec.cameras[image.camera_id]
        pose = image.cam_from_world().matrix()
        xc = xyz[sel] @ pose[:, :3].T + pose[:, 3]
        front = xc[:, 2] > 1e-9
        if not front.any():
            continue
        proj = np.asarray(cam.img_from_cam(xc[front])).reshape(-1, 2)
        err[sel[front]] = np.linalg.norm(proj - xy[sel[front]], axis=1)
    return err


def spread_point_ids(rec: pycolmap.Reconstruction, max_points: int) -> list[int]:
    """All 3D point ids of ``rec`` when there are at most ``max_points``, else ``max_points`` of them evenly
    spaced by id (deterministic), ascending."""
    ids = sorted(rec.point3D_ids())
    if len(ids) <= max_points:
        return ids
    return [ids[i] for i in np.linspace(0, len(ids) - 1, max_points).round().astype(int)]


def median_error(rec: pycolmap.Reconstruction, max_points: int = 1000) -> tuple[float, int]:
    """Median reprojection error (pixels) over the observations of at most ``max_points`` 3D points
    (:func:`spread_point_ids`; a median needs no more), and the model's observation count."""
    err = observation_residuals(rec, spread_point_ids(rec, max_points))[3]
    return (float(np.median(err)) if len(err) else 0.0), rec.compute_num_observations()


def _observation_counts(rec: pycolmap.Reconstruction) -> dict[int, int]:
    return {iid: rec.images[iid].num_points3D for iid in rec.reg_image_ids()}


def _deregister_weak(rec: pycolmap.Reconstruction, before: dict[int, int], min_obs: int) -> int:
    """Deregister the frames the filter left with fewer than ``min_obs`` observations and fewer than half
    of what they had (a frame the mapper registered on few observations keeps them)."""
    n = 0
    for iid, count in _observation_counts(rec).items():
        if count < min(min_obs, 0.5 * before.get(iid, 0)):
            rec.deregister_frame(rec.images[iid].frame_id)  # also deletes the frame's observations
            n += 1
    return n


def refine(rec: pycolmap.Reconstruction, p: RefineParams) -> RefineReport:
    """Refine ``rec`` in place (see the module doc) and report what was done."""
    scale, n_obs = median_error(rec, p.scale_points)
    if p.rounds <= 0 or n_obs == 0:
        return RefineReport(n_obs, scale, 0, 0, scale)
    n_dropped = 0
    n_dereg = 0
    s = scale
    before = _observation_counts(rec)
    for _ in range(p.rounds):
        threshold = float(np.clip(p.filter_factor * s, p.min_filter_px, p.max_filter_px))
        # deletes the observations beyond the threshold, and points left with one
        n_dropped += pycolmap.ObservationManager(rec).filter_points3D_with_large_reprojection_error(
            threshold, set(rec.point3D_ids())
        )
        n_dereg += _deregister_weak(rec, before, p.min_frame_observations)
        if rec.num_reg_images() < 2:
            break
        opts = pycolmap.BundleAdjustmentOptions()
        opts.refine_focal_length = p.refine_intrinsics
        opts.refine_extra_params = p.refine_intrinsics
        opts.refine_principal_point = p.refine_principal_point
        opts.print_summary = False
        opts.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
        opts.ceres.loss_function_scale = max(p.loss_factor * s, p.min_loss_px)
        opts.ceres.solver_options.function_tolerance = p.function_tolerance
        opts.ceres.solver_options.max_num_iterations = p.max_iterations
        opts.ceres.solver_options.num_threads = p.num_threads
        pycolmap.bundle_adjustment(rec, opts)
        s = median_error(rec, p.scale_points)[0]
    return RefineReport(n_obs, scale, n_dropped, n_dereg, s)
