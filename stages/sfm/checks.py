"""Heuristic checks of a reconstruction (the paper's filters plus guards against wrong-but-registered models).

Definitions (all on the clip's shared camera, the largest model):

- ``registered_ratio``: registered frames / frames.
- ``fov_deg``: field of view along the longer image side, 2 atan(L / 2f).
- ``distortion_ratio``: at the image corner (0, 0), |r_d - r_u| / r_d, where r_d is the corner's distance to the
  principal point and r_u the distance at which the corner's undistorted ray lands in the pinhole image.
- ``homography_ratio``: median over verified pairs of (homography inliers / fundamental inliers), from the
  matches stage; near 1 when every pair is explained by a homography: pure rotation (or a planar scene), where
  depth is unobservable. Checked before mapping.
- ``median_parallax_deg``: median over 3D points of the widest angle between the rays of its observations.
- ``pair_consistency``: share of verified image pairs (up to a cap, most inliers first) whose relative pose,
  re-estimated from their matches with the refined camera (USAC essential matrix), agrees with the model's
  (rotation within ``max_rot_err`` and translation direction within ``max_dir_err``).
- ``mapper_agreement``: share of frame pairs, over the frames both models registered, whose relative poses
  in this model and in the other mapper's agree (rotation and, for baselines of at least 5 % of the scene
  depth, translation direction within 5 degrees). Run when a model's own witnesses are not unanimous or
  the clip has movers: the incremental and the global mapper go wrong in different ways, so two models
  that disagree mean at least one of them is wrong, and the clip cannot be trusted.
- ``focal_sensitivity``: how much the data pins the focal length down. The model is bundle-adjusted with
  the focal length held at f / k, f and k f (k = 1.25; poses, points and distortion free) and the value
  is min(median reprojection error at f / k, at k f) / median error at f. About 1 when a 25 % wrong focal
  length explains the images as well as the estimate (forward motion without rotation: focal length
  and depth trade off), so the estimate is arbitrary and so are the poses. Only when the focal length was
  estimated.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import pycolmap

from stages.common.cv_rng import seed_for_pair
from stages.common.geometry import angle_between_deg, relative_pose, rotation_angle_deg


@dataclass(frozen=True)
class Thresholds:
    """Check thresholds; see the module doc for definitions. None disables a check."""

    min_registered_ratio: float | None = 0.995
    min_fov_deg: float | None = 30.0
    max_fov_deg: float | None = 120.0
    max_distortion_ratio: float | None = 0.1
    max_homography_ratio: float | None = 0.95
    min_median_parallax_deg: float | None = 1.0
    max_reprojection_error: float | None = 2.0
    min_pair_consistency: float | None = 0.8
    min_focal_sensitivity: float | None = 1.1
    min_mapper_agreement: float | None = 0.9


def cam_from_world(image: pycolmap.Image) -> np.ndarray:
    """(3, 4) camera-from-world of a registered image, OpenCV axes."""
    return np.asarray(image.cam_from_world().matrix(), dtype=np.float64)


def fov_deg(camera: pycolmap.Camera) -> float:
    f = float(np.mean([camera.focal_length_x, camera.focal_length_y]))
    return float(np.degrees(2 * np.arctan(max(camera.width, camera.height) / (2 * f))))


def distortion_ratio(camera: pycolmap.Camera) -> float:
    c = np.array([camera.principal_point_x, camera.principal_point_y])
    corner = np.array([[0.0, 0.0]])
    ray = np.asarray(camera.cam_from_img(corner)).reshape(-1, 2)[0]
    r_u = float(np.linalg.norm(ray * np.array([camera.focal_length_x, camera.focal_length_y])))
    r_d = float(np.linalg.norm(corner[0] - c))
    return abs(r_d - r_u) / max(r_d, 1e-9)


def median_parallax_deg(rec: pycolmap.Reconstruction, max_points: int = 20000, seed: int = 0) -> float:
    centres = {iid: np.asarray(im.projection_center()) for iid, im in rec.images.items()}
    ids = list(rec.points3D.keys())
    if not ids:
        return 0.0
    if len(ids) > max_points:
        ids = list(np.random.default_rng(seed).choice(ids, max_points, replace=False))
    angles = np.empty(len(ids))
    for k, pid in enumerate(ids):
        p = rec.points3D[int(pid)]
        cs = np.array([centres[el.image_id] for el in p.track.elements])
        rays = p.xyz - cs
        rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-12)
        cos = np.clip(rays @ rays.T, -1.0, 1.0)
        angles[k] = np.degrees(np.arccos(cos.min()))
    return float(np.median(angles))


def pair_consistency(
    rec: pycolmap.Reconstruction,
    image_ids: Sequence[int],
    keypoints: Sequence[np.ndarray],
    matches: dict[tuple[int, int], np.ndarray],
    max_pairs: int = 150,
    max_rot_err: float = 5.0,
    max_dir_err: float = 25.0,
    min_matches: int = 40,
    min_inlier_share: float = 0.8,
    min_baseline_ratio: float = 0.05,
    h_ratios: dict[tuple[int, int], float] | None = None,
    max_h_ratio: float = 0.85,
) -> tuple[float, int]:
    """(share of consistent pairs, pairs tested); (1.0, 0) when no pair qualifies.

    Each pair's relative pose is re-estimated on its own (essential matrix with the model's camera) and
    compared with the model's: rotation within ``max_rot_err`` degrees and, when the model baseline is at
    least ``min_baseline_ratio`` of the median scene depth, translation direction within ``max_dir_err``.
    A two-view estimate that explains less than ``min_inlier_share`` of the pair's matches is not a
    reliable witness and the pair is not tested; nor is a pair whose matches a homography explains almost
    as well as the fundamental matrix (``h_ratios[pair] >= max_h_ratio``: a near-planar view or little
    parallax, where the essential matrix has a second, wrong decomposition: fox at 270 x 480 gave 5-50 degree
    witness rotation errors on a model with AUC@3 98.8, every one from a pair with an H/F ratio of 0.87-0.97).
    This catches wrong but fully registered models
    (colmap/glomap #145), which disagree with the two-view geometry they were built from.
    """
    reg = set(rec.reg_image_ids())
    cam = next(iter(rec.cameras.values()))
    f = float(np.mean([cam.focal_length_x, cam.focal_length_y]))
    depth = _median_depths(rec)
    cand = [
        (len(m), p)
        for p, m in matches.items()
        if len(m) >= min_matches
        and image_ids[p[0]] in reg
        and image_ids[p[1]] in reg
        and (h_ratios is None or h_ratios.get(p, 0.0) < max_h_ratio)
    ]
    cand.sort(reverse=True)
    ok = tested = 0
    for _, (i, j) in cand[:max_pairs]:
        m = matches[(i, j)]
        x1 = np.asarray(cam.cam_from_img(keypoints[i][m[:, 0]].astype(np.float64))).reshape(-1, 2)
        x2 = np.asarray(cam.cam_from_img(keypoints[j][m[:, 1]].astype(np.float64))).reshape(-1, 2)
        seed_for_pair(i, j)  # same pair, same USAC estimate
        e, mask = cv2.findEssentialMat(x1, x2, np.eye(3), cv2.USAC_MAGSAC, 0.999, 1.5 / f)
        if e is None or e.shape != (3, 3):
            continue
        n_in, r, t, _ = cv2.recoverPose(e, x1, x2, np.eye(3), mask=mask)
        if n_in < max(min_matches // 2, min_inlier_share * len(m)):
            continue
        rel = relative_pose(cam_from_world(rec.images[image_ids[i]]), cam_from_world(rec.images[image_ids[j]]))
        tested += 1
        rot_err = float(rotation_angle_deg(rel[:, :3].T @ r))
        dir_err = float(angle_between_deg(rel[:, 3], t.ravel()))
        scale = depth.get(image_ids[i], 0.0)
        short = scale > 0 and float(np.linalg.norm(rel[:, 3])) < min_baseline_ratio * scale
        ok += int(rot_err <= max_rot_err and (short or dir_err <= max_dir_err))
    return (ok / tested if tested else 1.0), tested


def mapper_agreement(
    rec: pycolmap.Reconstruction,
    other: pycolmap.Reconstruction | None,
    max_err_deg: float = 5.0,
    min_baseline_ratio: float = 0.05,
    min_common: int = 3,
) -> float:
    """Share of frame pairs (i < j, frames registered in both models, matched by image name) whose relative
    rotations differ by at most ``max_err_deg`` and, when the pair's baseline in ``rec`` is at least
    ``min_baseline_ratio`` of frame i's median scene depth, whose translation directions do too. 0 when
    ``other`` is None or the models share fewer than ``min_common`` frames."""
    if other is None:
        return 0.0
    by_name = {im.name: iid for iid, im in other.images.items() if im.has_pose}
    common = [(iid, by_name[im.name]) for iid, im in rec.images.items() if im.has_pose and im.name in by_name]
    if len(common) < min_common:
        return 0.0
    depth = _median_depths(rec)
    pa = [cam_from_world(rec.images[a]) for a, _ in common]
    pb = [cam_from_world(other.images[b]) for _, b in common]
    ok = total = 0
    for i in range(len(common)):
        for j in range(i + 1, len(common)):
            ra, rb = relative_pose(pa[i], pa[j]), relative_pose(pb[i], pb[j])
            good = float(rotation_angle_deg(ra[:, :3].T @ rb[:, :3])) <= max_err_deg
            scale = depth.get(common[i][0], 0.0)
            if good and scale > 0 and float(np.linalg.norm(ra[:, 3])) >= min_baseline_ratio * scale:
                good = float(angle_between_deg(ra[:, 3], rb[:, 3])) <= max_err_deg
            ok += int(good)
            total += 1
    return ok / total


def _median_depths(rec: pycolmap.Reconstruction) -> dict[int, float]:
    """Median z-depth (model units) of the 3D points each registered image observes."""
    per_image: dict[int, list[np.ndarray]] = {}
    for p in rec.points3D.values():
        for el in p.track.elements:
            per_image.setdefault(el.image_id, []).append(p.xyz)
    out = {}
    for iid, pts in per_image.items():
        if iid in rec.images and rec.images[iid].has_pose:
            pose = cam_from_world(rec.images[iid])
            z = np.asarray(pts) @ pose[2, :3] + pose[2, 3]
            out[iid] = float(np.median(z[z > 0])) if (z > 0).any() else 0.0
    return out


def observation_errors(rec: pycolmap.Reconstruction) -> np.ndarray:
    """(M,) reprojection error, pixels, of every observation of every 3D point (1e3 for a point behind
    its camera)."""
    per_image: dict[int, tuple[list[np.ndarray], list[int]]] = {}
    for p in rec.points3D.values():
        for el in p.track.elements:
            xs, idx = per_image.setdefault(el.image_id, ([], []))
            xs.append(p.xyz)
            idx.append(el.point2D_idx)
    out = []
    for iid, (xs, idx) in per_image.items():
        image = rec.images[iid]
        cam = rec.cameras[image.camera_id]
        pose = cam_from_world(image)
        xc = np.asarray(xs) @ pose[:, :3].T + pose[:, 3]
        uv = np.array([image.points2D[i].xy for i in idx])
        err = np.full(len(xc), 1e3)
        front = xc[:, 2] > 1e-9
        if front.any():
            proj = np.asarray(cam.img_from_cam(xc[front])).reshape(-1, 2)
            err[front] = np.linalg.norm(proj - uv[front], axis=1)
        out.append(err)
    return np.concatenate(out) if out else np.zeros(0)


def _adjusted_with_focal(rec: pycolmap.Reconstruction, factor: float) -> pycolmap.Reconstruction:
    """A copy of ``rec`` bundle-adjusted with every camera's focal length(s) scaled by ``factor`` and
    held fixed (principal point fixed; poses, points and distortion refined)."""
    out = pycolmap.Reconstruction(rec)
    for cam in out.cameras.values():
        params = np.array(cam.params, dtype=np.float64)
        params[list(cam.focal_length_idxs())] *= factor
        cam.params = params
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = False
    opts.refine_principal_point = False
    opts.refine_extra_params = True
    opts.print_summary = False
    pycolmap.bundle_adjustment(out, opts)
    return out


def subsampled(rec: pycolmap.Reconstruction, max_points: int) -> pycolmap.Reconstruction:
    """``rec`` itself when it has at most ``max_points`` 3D points, else a copy keeping an even spread of
    them (evenly spaced point ids, deterministic); cameras and poses are unchanged."""
    ids = sorted(rec.point3D_ids())
    if len(ids) <= max_points:
        return rec
    keep = {ids[i] for i in np.linspace(0, len(ids) - 1, max_points).round().astype(int)}
    out = pycolmap.Reconstruction(rec)
    for pid in ids:
        if pid not in keep:
            out.delete_point3D(pid)
    return out


def focal_sensitivity(rec: pycolmap.Reconstruction, factor: float = 1.25, max_points: int = 3000) -> float:
    """min(median error at f / factor, at factor x f) / median error at f; see the module doc.

    The three bundle adjustments run on at most ``max_points`` of the model's points (a median over
    thousands of observations does not need them all; fox: 1.2 s -> 0.3 s per adjustment)."""
    floor = 1e-6  # pixels: noise-free data (both errors ~0) reads as unobservable, not as a division by zero
    rec = subsampled(rec, max_points)
    base = float(np.median(observation_errors(_adjusted_with_focal(rec, 1.0))))
    off = [float(np.median(observation_errors(_adjusted_with_focal(rec, k)))) for k in (1 / factor, factor)]
    return (min(off) + floor) / (base + floor)


def homography_ratio(two_view: Sequence[dict]) -> float:
    """Median h_ratio over the verified pairs of the matches stage's two_view.json entries (0 when none)."""
    h = [p["h_ratio"] for p in two_view if p.get("inliers", 0) > 0]
    return float(np.median(h)) if h else 0.0


def first_failure(values: dict[str, float], th: Thresholds) -> tuple[str, float] | None:
    """The first failed check as (name, value), in a fixed order, or None when all pass."""
    rules = [
        ("registered_ratio", th.min_registered_ratio, None),
        ("fov_deg", th.min_fov_deg, th.max_fov_deg),
        ("distortion_ratio", None, th.max_distortion_ratio),
        ("homography_ratio", None, th.max_homography_ratio),
        ("median_parallax_deg", th.min_median_parallax_deg, None),
        ("mean_reprojection_error", None, th.max_reprojection_error),
        ("pair_consistency", th.min_pair_consistency, None),
        ("mapper_agreement", th.min_mapper_agreement, None),
        ("focal_sensitivity", th.min_focal_sensitivity, None),
    ]
    for name, lo, hi in rules:
        v = values.get(name)
        if v is None:
            continue
        if (lo is not None and v < lo) or (hi is not None and v > hi) or not np.isfinite(v):
            return name, float(v)
    return None
