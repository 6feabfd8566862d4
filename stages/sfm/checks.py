"""Checks of a reconstruction: the paper's filters (registration, field of view, distortion) and guards against
wrong but registered models (pair consistency, mapper agreement, pose and focal-length uncertainty, focal
sensitivity).

Each function computes one check's value on the largest model; :func:`first_failure` applies
:class:`Thresholds` in a fixed order. A clip has one shared camera, or one per frame for a photo collection;
then every camera must pass. What each check measures, its threshold and why: ``docs/pipeline.md`` (sfm).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import pycolmap

from stages.common.cv_rng import seed_for_pair
from stages.common.geometry import angle_between_deg, relative_pose, rotation_angle_deg
from stages.common.threads import thread_map
from stages.common.usac import find_essential
from stages.sfm.refine import observation_residuals, spread_point_ids
from stages.sfm.uncertainty import CovarianceError, pose_uncertainty


@dataclass(frozen=True)
class Thresholds:
    """Check thresholds (definitions: docs/pipeline.md). None disables a check."""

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
    max_rotation_uncertainty_deg: float | None = 1.0
    max_direction_uncertainty_deg: float | None = 1.0
    min_witness_coverage: float | None = 0.0
    max_focal_uncertainty_pct: float | None = 3.0
    max_initialiser_rotation_deg: float | None = 5.0
    max_initialiser_focal_change: float | None = None


def cam_from_world(image: pycolmap.Image) -> np.ndarray:
    """(3, 4) camera-from-world of a registered image, OpenCV axes."""
    return np.asarray(image.cam_from_world().matrix(), dtype=np.float64)


def fov_deg(camera: pycolmap.Camera) -> float:
    """Field of view along the longer image side, degrees: 2 atan(L / 2f), f the mean of fx, fy."""
    f = float(np.mean([camera.focal_length_x, camera.focal_length_y]))
    return float(np.degrees(2 * np.arctan(max(camera.width, camera.height) / (2 * f))))


def distortion_ratio(camera: pycolmap.Camera) -> float:
    """At the image corner (0, 0): |r_d - r_u| / r_d, where r_d is the corner's distance to the principal
    point and r_u the distance at which the corner's undistorted ray lands in the pinhole image."""
    c = np.array([camera.principal_point_x, camera.principal_point_y])
    corner = np.array([[0.0, 0.0]])
    ray = np.asarray(camera.cam_from_img(corner)).reshape(-1, 2)[0]
    r_u = float(np.linalg.norm(ray * np.array([camera.focal_length_x, camera.focal_length_y])))
    r_d = float(np.linalg.norm(corner[0] - c))
    return abs(r_d - r_u) / max(r_d, 1e-9)


def registered_cameras(rec: pycolmap.Reconstruction) -> list[pycolmap.Camera]:
    """The cameras of the registered frames, each once, by camera id."""
    return [rec.cameras[c] for c in sorted({rec.images[i].camera_id for i in rec.reg_image_ids()})]


def mean_focal(camera: pycolmap.Camera) -> float:
    return float(np.mean([camera.focal_length_x, camera.focal_length_y]))


def clip_fov_deg(cameras: Sequence[pycolmap.Camera], lo: float | None, hi: float | None) -> float:
    """:func:`fov_deg` of the one camera; of several, the one farthest outside [``lo``, ``hi``] (None = open
    end), or the median when all are inside."""
    fovs = np.array([fov_deg(c) for c in cameras])
    below = lo - fovs if lo is not None else np.zeros_like(fovs)
    above = fovs - hi if hi is not None else np.zeros_like(fovs)
    worst = np.maximum(below, above)
    k = int(np.argmax(worst))
    return float(fovs[k]) if worst[k] > 0 else float(np.median(fovs))


def median_parallax_deg(rec: pycolmap.Reconstruction, max_points: int = 2000) -> float:
    """Median over at most ``max_points`` 3D points (:func:`spread_point_ids`) of the widest angle, degrees,
    between the rays of a point's observations (registered frames only)."""
    centres = {iid: np.asarray(rec.images[iid].projection_center()) for iid in rec.reg_image_ids()}
    ids = spread_point_ids(rec, max_points)
    if not ids:
        return 0.0
    angles = np.empty(len(ids))
    for k, pid in enumerate(ids):
        p = rec.points3D[int(pid)]
        cs = np.array([centres[el.image_id] for el in p.track.elements])
        rays = p.xyz - cs
        rays /= np.maximum(np.linalg.norm(rays, axis=1, keepdims=True), 1e-12)
        cos = np.clip(rays @ rays.T, -1.0, 1.0)
        angles[k] = np.degrees(np.arccos(cos.min()))
    return float(np.median(angles))


@dataclass(frozen=True)
class PairWitness:
    """One frame pair re-estimated on its own: ``n_matches`` verified matches, ``n_witness`` of them within
    1.5 px (Sampson distance) of the pair's own essential matrix and ``n_model`` within 1.5 px of the
    model's relative pose; ``rot_err`` / ``dir_err``: degrees between the two-view and the model's relative
    rotation / translation direction (diagnostics: ill-conditioned on weak pairs)."""

    i: int
    j: int
    n_matches: int
    n_witness: int
    n_model: int
    rot_err: float
    dir_err: float

    @property
    def explained_share(self) -> float:
        return self.n_model / self.n_witness if self.n_witness else 0.0


def pair_witnesses(
    rec: pycolmap.Reconstruction,
    image_ids: Sequence[int],
    keypoints: Sequence[np.ndarray],
    matches: dict[tuple[int, int], np.ndarray],
    max_pairs: int = 150,
    min_matches: int = 40,
    min_inlier_share: float = 0.8,
    h_ratios: dict[tuple[int, int], float] | None = None,
    max_h_ratio: float = 0.85,
    threshold_px: float = 1.5,
    threads: int = 2,
) -> list[PairWitness]:
    """Verified pairs (most matches first, up to ``max_pairs``, both frames registered) with their own
    relative pose (USAC essential matrix on the model's refined cameras) set beside the model's.

    Not witnesses: a pair with fewer than ``min_matches``, one whose two-view estimate explains less than
    ``min_inlier_share`` of its matches, and one whose matches a homography explains almost as well as the
    fundamental matrix (``h_ratios[pair] >= max_h_ratio``: a near-planar view or little parallax, where many
    essential matrices fit)."""
    reg = set(rec.reg_image_ids())
    cand = [
        (len(m), p)
        for p, m in matches.items()
        if len(m) >= min_matches
        and image_ids[p[0]] in reg
        and image_ids[p[1]] in reg
        and (h_ratios is None or h_ratios.get(p, 0.0) < max_h_ratio)
    ]
    cand.sort(reverse=True)

    def witness(pair: tuple[int, int]) -> PairWitness | None:
        i, j = pair
        m = matches[(i, j)]
        ci = rec.cameras[rec.images[image_ids[i]].camera_id]
        cj = rec.cameras[rec.images[image_ids[j]].camera_id]
        thr = threshold_px / float(np.sqrt(mean_focal(ci) * mean_focal(cj)))  # pixels -> normalised units
        x1 = np.asarray(ci.cam_from_img(keypoints[i][m[:, 0]].astype(np.float64))).reshape(-1, 2)
        x2 = np.asarray(cj.cam_from_img(keypoints[j][m[:, 1]].astype(np.float64))).reshape(-1, 2)
        seed_for_pair(i, j)  # same pair, same USAC estimate, whichever thread runs it
        e, mask = find_essential(x1, x2, np.eye(3), thr)
        if e is None or e.shape != (3, 3):
            return None
        n_in, r, t, _ = cv2.recoverPose(e, x1, x2, np.eye(3), mask=mask)
        if n_in < max(min_matches // 2, min_inlier_share * len(m)):
            return None
        rel = relative_pose(cam_from_world(rec.images[image_ids[i]]), cam_from_world(rec.images[image_ids[j]]))
        return PairWitness(
            i,
            j,
            len(m),
            sampson_inliers(e, x1, x2, thr),
            sampson_inliers(essential_from_pose(rel), x1, x2, thr),
            float(rotation_angle_deg(rel[:, :3].T @ r)),
            float(angle_between_deg(rel[:, 3], t.ravel())),
        )

    pairs = [p for _, p in cand[:max_pairs]]
    # OpenCV's estimators release the GIL
    return [w for w in thread_map(witness, pairs, threads) if w is not None]


def pair_consistency(witnesses: Sequence[PairWitness], min_explained_share: float = 0.85) -> float:
    """Share of witnesses whose matches the model's relative pose explains nearly as well as their own
    essential matrix does (``explained_share >= min_explained_share``); 1.0 without witnesses.

    This catches wrong but fully registered models, which disagree with the two-view geometry they were
    built from. It asks whether the data prefer the pair's own geometry, not whether the two poses look
    alike: a weak pair's own estimate can be far off while the model is right (docs/benchmarks.md,
    "Measurements behind settings")."""
    if not witnesses:
        return 1.0
    return sum(w.explained_share >= min_explained_share for w in witnesses) / len(witnesses)


def essential_from_pose(rel: np.ndarray) -> np.ndarray:
    """(3, 3) essential matrix [t]x R of a (3, 4) relative pose [R | t] (x2^T E x1 = 0 on normalised image
    coordinates); zero for a zero baseline."""
    t = rel[:, 3] / max(float(np.linalg.norm(rel[:, 3])), 1e-300)
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    return tx @ rel[:, :3]


def sampson_inliers(e: np.ndarray, x1: np.ndarray, x2: np.ndarray, threshold: float) -> int:
    """Number of correspondences (N, 2) x1 <-> x2 (normalised image coordinates) whose Sampson distance to
    the epipolar geometry of ``e`` (3, 3) is below ``threshold`` (normalised units, i.e. pixels / focal)."""
    a = np.c_[x1, np.ones(len(x1))]
    b = np.c_[x2, np.ones(len(x2))]
    ea, eb = a @ e.T, b @ e
    denom = ea[:, 0] ** 2 + ea[:, 1] ** 2 + eb[:, 0] ** 2 + eb[:, 1] ** 2
    d2 = np.sum(b * ea, axis=1) ** 2 / np.maximum(denom, 1e-300)
    return int(np.count_nonzero((d2 < threshold**2) & (denom > 0)))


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


def witness_coverage(rec: pycolmap.Reconstruction, other: pycolmap.Reconstruction) -> float:
    """Share of ``rec``'s registered frames that ``other`` registered too (by image name): the frames whose
    poses :func:`mapper_agreement` could compare."""
    mine = {im.name for im in rec.images.values() if im.has_pose}
    theirs = {im.name for im in other.images.values() if im.has_pose}
    return len(mine & theirs) / max(1, len(mine))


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
    return observation_residuals(rec)[3]


def _adjusted_with_focal(
    rec: pycolmap.Reconstruction, factor: float, function_tolerance: float = 1e-4, num_threads: int = 1
) -> pycolmap.Reconstruction:
    """A copy of ``rec`` bundle-adjusted with every camera's focal length(s) scaled by ``factor`` and
    held fixed (principal point fixed; poses, points and distortion refined). ``function_tolerance``:
    Ceres's relative cost decrease at which it stops; 1e-4 moves the statistic little and saves most of the
    time (docs/benchmarks.md). ``num_threads``: Ceres threads (one is bit-reproducible;
    :class:`stages.sfm.refine.RefineParams`)."""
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
    opts.ceres.solver_options.function_tolerance = function_tolerance
    opts.ceres.solver_options.num_threads = num_threads
    pycolmap.bundle_adjustment(out, opts)
    return out


def subsampled(rec: pycolmap.Reconstruction, max_points: int) -> pycolmap.Reconstruction:
    """``rec`` itself when it has at most ``max_points`` 3D points, else a copy keeping an even spread of
    them (evenly spaced point ids, deterministic); cameras and poses are unchanged."""
    if rec.num_points3D() <= max_points:
        return rec
    keep = set(spread_point_ids(rec, max_points))
    out = pycolmap.Reconstruction(rec)
    for pid in list(out.point3D_ids()):
        if pid not in keep:
            out.delete_point3D(pid)
    return out


def focal_sensitivity(
    rec: pycolmap.Reconstruction, factor: float = 1.25, max_points: int = 1000, num_threads: int = 1
) -> float:
    """How much the data pin the focal length down: the model is bundle-adjusted with the focal length held
    at f / factor, f and factor x f (poses, points and distortion free), and the value is min(median
    reprojection error at f / factor, at factor x f) / median error at f. About 1 when a wrong focal length
    explains the images as well as the estimate (forward motion without rotation: focal length and depth
    trade off), so the estimate is arbitrary.

    The three bundle adjustments run on at most ``max_points`` of the model's points, evenly spaced by
    point id (:func:`subsampled`; a median over thousands of observations does not need them all)."""
    floor = 1e-6  # pixels: noise-free data (both errors ~0) reads as unobservable, not as a division by zero
    rec = subsampled(rec, max_points)

    def median_at(k: float) -> float:
        return float(np.median(observation_errors(_adjusted_with_focal(rec, k, num_threads=num_threads))))

    base = median_at(1.0)
    off = [median_at(k) for k in (1 / factor, factor)]
    return (min(off) + floor) / (base + floor)


def uncertainty_values(
    rec: pycolmap.Reconstruction, intrinsics_estimated: bool, num_threads: int = 1
) -> dict[str, float]:
    """``rotation_uncertainty_deg`` and ``direction_uncertainty_deg``: the largest predicted RMS rotation
    and translation-direction error of a frame, degrees; with estimated intrinsics also
    ``focal_uncertainty_pct``, the largest predicted RMS focal-length error, percent
    (:mod:`stages.sfm.uncertainty`). All inf when the covariance cannot be computed (a rank-deficient model
    is not trusted)."""
    keys = ["rotation_uncertainty_deg", "direction_uncertainty_deg"]
    if intrinsics_estimated:
        keys.append("focal_uncertainty_pct")
    try:
        u = pose_uncertainty(rec, intrinsics_estimated, num_threads=num_threads)
    except CovarianceError:
        return dict.fromkeys(keys, float("inf"))
    values = {keys[0]: u.worst_rotation(), keys[1]: u.worst_direction()}
    focal = u.worst_focal()
    if intrinsics_estimated and focal is not None:
        values["focal_uncertainty_pct"] = focal
    return values


def homography_ratio(two_view: Sequence[dict]) -> float:
    """Median h_ratio over the verified pairs of the matches stage's two_view.json entries (0 when none)."""
    h = [p["h_ratio"] for p in two_view if p.get("inliers", 0) > 0]
    return float(np.median(h)) if h else 0.0


def rotation_change_deg(
    cam_from_worlds: np.ndarray, known: np.ndarray, rec: pycolmap.Reconstruction, image_ids: Sequence[int]
) -> float:
    """Largest angle, degrees, between a frame pair's relative rotation in ``cam_from_worlds`` ``(N, 3, 4)``
    (frames flagged ``known``) and in ``rec`` (image ids ``image_ids`` in frame order), over the pairs
    registered in both; 0 with fewer than two such frames."""
    reg = set(rec.reg_image_ids())
    both = [q for q in range(len(image_ids)) if known[q] and int(image_ids[q]) in reg]
    given = {q: cam_from_worlds[q][:, :3] for q in both}
    model = {q: cam_from_world(rec.images[int(image_ids[q])])[:, :3] for q in both}
    worst = 0.0
    for a, i in enumerate(both):
        for j in both[a + 1 :]:
            d = (given[i] @ given[j].T) @ (model[i] @ model[j].T).T
            worst = max(worst, float(rotation_angle_deg(d)))
    return worst


#: What each check that can reject a clip measures, by check name (the rows' ``failed_check``); a
#: rejection's reason code is ``sfm.<check>`` (:func:`reason_code`).
CHECKS = {
    "uniform_size": "frames of several sizes while sfm.cameras = 'shared' asks for one camera",
    "registered_ratio": "registered frames / frames (also: no reconstruction at all)",
    "fov_deg": "field of view along the longer side outside [min_fov_deg, max_fov_deg]",
    "distortion_ratio": "lens distortion at the image corner",
    "homography_ratio": "median H/F inlier ratio of verified pairs: rotation only or a planar scene",
    "median_parallax_deg": "median widest triangulation angle over points",
    "mean_reprojection_error": "mean reprojection error, pixels",
    "pair_consistency": "share of two-view witness pairs whose matches the model explains",
    "rotation_uncertainty_deg": "largest predicted RMS rotation error of a frame",
    "direction_uncertainty_deg": "largest predicted RMS translation-direction error of a frame",
    "mapper_agreement": "share of frame pairs whose poses agree across the two mappers",
    "witness_coverage": "share of the model's frames the cross-checking mapper registered too",
    "focal_sensitivity": "error rise at a 25 % wrong focal length: the frames do not determine it",
    "focal_uncertainty_pct": "largest predicted RMS error of an estimated focal length",
    "initialiser_rotation_deg": "largest change of a relative rotation from the initialiser's cameras",
    "initialiser_focal_change": "the refined focal length left initialiser_focal_bound around the prior",
}


def reason_code(check: str) -> str:
    """The reason code of a rejection by ``check`` (a key of :data:`CHECKS`, which documents them)."""
    return f"sfm.{check}"


#: What each rejection code means.
REASON_CODES = {reason_code(name): meaning for name, meaning in CHECKS.items()}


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
        ("rotation_uncertainty_deg", None, th.max_rotation_uncertainty_deg),
        ("direction_uncertainty_deg", None, th.max_direction_uncertainty_deg),
        ("mapper_agreement", th.min_mapper_agreement, None),
        ("initialiser_rotation_deg", None, th.max_initialiser_rotation_deg),
        ("initialiser_focal_change", None, th.max_initialiser_focal_change),
        ("witness_coverage", th.min_witness_coverage, None),
        ("focal_sensitivity", th.min_focal_sensitivity, None),
        ("focal_uncertainty_pct", None, th.max_focal_uncertainty_pct),
    ]
    for name, lo, hi in rules:
        v = values.get(name)
        if v is None or (lo is None and hi is None):  # not measured, or the check is off
            continue
        if (lo is not None and v < lo) or (hi is not None and v > hi) or not np.isfinite(v):
            return name, float(v)
    return None
