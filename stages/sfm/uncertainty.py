"""How firmly a reconstruction's data hold each camera: predicted RMS errors of every frame's rotation and
translation direction, and of every estimated focal length, from the bundle adjustment's covariance.

A sparse model can fit its observations as well as a right one while some pose is barely held by its points,
and a model made of two parts that meet in one frame has no determined relative scale (scaling one part about
that frame's centre changes no reprojection); both show as large predicted errors. A model that is wrong but
firmly held scores as low as a right one: that is for the other checks.

Method (:func:`pose_uncertainty`): ``pycolmap.estimate_ba_covariance`` over every registered frame and point,
intrinsics variable when they were estimated, under COLMAP's two-camera gauge; the covariance is scaled by the
noise variance of :func:`noise_sigma`. Pose values are relative to the gauge's reference frame, in degrees;
focal values in percent of the focal length. The cost grows with the frames and the track lengths (the reduced
camera matrix is a dense 6 N x 6 N). It is a linear prediction at the model's noise level, blind to what the
noise model leaves out (movers, rolling shutter, a lens the camera model does not fit).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pycolmap

from stages.sfm.refine import observation_residuals

#: median of the norm of a 2-D isotropic Gaussian with unit sigma per coordinate: sqrt(2 ln 2)
_RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))
#: tangent -> (rotation vector, translation): Ceres's quaternion tangent is half the rotation vector
_TANGENT_SCALE = np.array([2.0, 2.0, 2.0, 1.0, 1.0, 1.0])


class CovarianceError(RuntimeError):
    """The bundle-adjustment covariance could not be computed (a rank-deficient problem)."""


@dataclass(frozen=True)
class PoseUncertainty:
    """Predicted RMS errors, degrees, of each registered frame relative to the reference frame ``reference``
    (which has none): ``rotation_deg[image_id]``; ``direction_deg[image_id]`` of the translation direction
    (absent for frames whose centre lies too close to the reference's). ``noise_px``: the estimated
    observation noise, pixels per coordinate. ``focal_pct[camera_id]``: predicted RMS error of each
    estimated focal length (the larger of fx, fy), percent of the focal length; empty when the intrinsics
    were given."""

    reference: int
    noise_px: float
    rotation_deg: dict[int, float]
    direction_deg: dict[int, float]
    focal_pct: dict[int, float] = field(default_factory=dict)

    def worst_rotation(self) -> float:
        """The largest rotation value of any frame, degrees (0 for a model of one frame)."""
        return max([*self.rotation_deg.values(), 0.0])

    def worst_direction(self) -> float:
        """The largest direction value of any frame, degrees (0 when no frame has one)."""
        return max([*self.direction_deg.values(), 0.0])

    def worst_focal(self) -> float | None:
        """The largest focal-length value of any camera, percent; None when no focal length was estimated."""
        return max(self.focal_pct.values()) if self.focal_pct else None


def noise_sigma(rec: pycolmap.Reconstruction) -> float:
    """Observation noise, pixels per coordinate: sigma = median reprojection error / sqrt(2 ln 2) (the median
    norm of a 2-D Gaussian error with unit sigma per coordinate), times sqrt(residuals / (residuals -
    parameters)) for the degrees of freedom the fit used."""
    errors = observation_residuals(rec)[3]
    errors = errors[errors < 1e3]
    if errors.size == 0:
        return 0.0
    n_res = 2 * errors.size
    n_params = 3 * rec.num_points3D() + 6 * rec.num_reg_images() - 7
    dof = np.sqrt(n_res / max(n_res - n_params, 1))
    return float(np.median(errors)) / _RAYLEIGH_MEDIAN * float(dof)


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def _median_depth(rec: pycolmap.Reconstruction) -> float:
    """Median z-depth (model units) over every observation of every registered frame (1 when none)."""
    depths = []
    for image_id in rec.reg_image_ids():
        im = rec.images[image_id]
        ids = [p.point3D_id for p in im.points2D if p.has_point3D()]
        if ids:
            pose = np.asarray(im.cam_from_world().matrix())
            xyz = np.array([rec.points3D[i].xyz for i in ids])
            depths.append(xyz @ pose[2, :3] + pose[2, 3])
    return float(np.median(np.concatenate(depths))) if depths else 1.0


def pose_uncertainty(
    rec: pycolmap.Reconstruction, refine_intrinsics: bool = True, min_baseline: float = 0.05, num_threads: int = 1
) -> PoseUncertainty:
    """Pose uncertainty of every registered frame of ``rec``, which is not changed (the covariance is
    evaluated at its current parameters; nothing is optimised). ``refine_intrinsics``: focal length and extra
    parameters are variables (estimated intrinsics), else constant (a given calibration). ``min_baseline``:
    share of the median point depth under which a frame's centre is too close to the reference's for a
    translation direction. ``num_threads``: Ceres threads (its default is every core). Raises
    :class:`CovarianceError` when the covariance cannot be computed.

    Gauge: one frame's pose is constant (the reference) and one translation coordinate of a second frame fixes
    the scale (the one along which that frame's centre lies farthest from the reference's, in the reference's
    camera axes; its row and column are restored as zeros). The points are eliminated by the Schur complement;
    the poses' covariance (tangent space: rotation, then the camera-from-world translation) is the inverse of
    the reduced camera matrix times the noise variance. Ceres's quaternion tangent is half the rotation
    angle, so the rotation vector is twice the tangent.

    Per frame: the rotation value is sqrt(trace) of the rotation vector's covariance, the RMS angle of the
    rotation error; the direction value, for frames whose centre lies at least ``min_baseline`` from the
    reference's, is the RMS spread of the camera centre perpendicular to the baseline, over the baseline's
    length (d(centre) = -R^T [t]x w - R^T dt). Focal values come from the intrinsics block (the principal
    point is constant and left out). A Monte Carlo run cannot see an exact null mode (a bundle adjustment
    started at the truth has no gradient along it)."""
    cov, focal_determined = _pose_covariance(rec, refine_intrinsics, num_threads)
    blocks = {i: cov.get_cam_cov_from_world(i) for i in rec.reg_image_ids()}
    constant = [i for i, b in blocks.items() if b is None]
    if len(constant) != 1:
        raise CovarianceError(f"expected one constant reference pose, found {len(constant)}")
    ref = constant[0]
    min_dist = min_baseline * _median_depth(rec)
    variance = noise_sigma(rec) ** 2
    rotation, direction = {}, {}
    for image_id, block in blocks.items():
        if block is None:
            continue
        c = variance * np.asarray(block, dtype=np.float64)
        rotation[image_id], d = _frame_errors(rec, image_id, ref, c, min_dist)
        if d is not None:
            direction[image_id] = d
    if not refine_intrinsics:
        focal = {}
    elif focal_determined:
        focal = _focal_pct(rec, cov, variance)
    else:
        focal = {camera_id: float("inf") for camera_id in rec.cameras}
    return PoseUncertainty(ref, float(np.sqrt(variance)), rotation, direction, focal)


def _pose_covariance(
    rec: pycolmap.Reconstruction, refine_intrinsics: bool, num_threads: int
) -> tuple[pycolmap.BACovariance, bool]:
    """The bundle adjustment's covariance of ``rec`` under the two-camera gauge (intrinsics variable when
    ``refine_intrinsics``), and whether it has the intrinsics blocks (false: the focal length is not
    determined). Raises :class:`CovarianceError` when not even the poses' covariance can be computed."""
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        config.add_image(image_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = refine_intrinsics
    options.refine_extra_params = refine_intrinsics
    options.refine_principal_point = False
    options.print_summary = False
    options.ceres.solver_options.num_threads = num_threads
    # ALL: the intrinsics blocks too (with POSES their entries are not computed); the points are still
    # eliminated first, at the cost of POSES (docs/benchmarks.md). When the intrinsics are not determined (a
    # rectified stereo pair's focal length) ALL has no inverse and POSES still gives the poses': the focal
    # values are then infinite
    focal_determined = True
    cov = _covariance(rec, options, config, pycolmap.BACovarianceOptionsParams.ALL)
    if cov is None and refine_intrinsics:
        focal_determined = False
        cov = _covariance(rec, options, config, pycolmap.BACovarianceOptionsParams.POSES)
    if cov is None:
        raise CovarianceError("bundle-adjustment covariance not computable (rank-deficient problem)")
    return cov, focal_determined


def _frame_errors(
    rec: pycolmap.Reconstruction, image_id: int, ref: int, c: np.ndarray, min_dist: float
) -> tuple[float, float | None]:
    """Frame ``image_id``'s predicted RMS rotation error and translation-direction error, degrees, from its
    pose covariance ``c`` (6 x 6 in the tangent space, or 5 x 5 for the scale-fixing frame) relative to the
    reference frame ``ref``; the direction None when its centre lies within ``min_dist`` of the reference's."""
    ref_pose = np.asarray(rec.images[ref].cam_from_world().matrix())
    ref_centre = np.asarray(rec.images[ref].projection_center())
    centre = np.asarray(rec.images[image_id].projection_center())
    baseline = centre - ref_centre
    if c.shape[0] == 5:
        # the scale-fixing frame: COLMAP holds constant the translation coordinate along which the frame's
        # centre lies farthest from the reference's, in the reference's camera axes
        k = 3 + int(np.argmax(np.abs(ref_pose[:, :3] @ baseline)))
        c = np.insert(np.insert(c, k, 0.0, axis=0), k, 0.0, axis=1)
    c = c * np.outer(_TANGENT_SCALE, _TANGENT_SCALE)
    rotation = float(np.degrees(np.sqrt(max(float(np.trace(c[:3, :3])), 0.0))))
    length = float(np.linalg.norm(baseline))
    if length < min_dist:
        return rotation, None
    # centre = -R^T t; with R' = exp([w]x) R and t' = t + dt: d(centre) = -R^T [t]x w - R^T dt
    pose = np.asarray(rec.images[image_id].cam_from_world().matrix())
    r, t = pose[:, :3], pose[:, 3]
    jac = -np.hstack([r.T @ _skew(t), r.T])
    c_centre = jac @ c @ jac.T
    u = baseline / length
    perp = np.eye(3) - np.outer(u, u)
    spread = float(np.trace(perp @ c_centre @ perp))
    return rotation, float(np.degrees(np.sqrt(max(spread, 0.0)) / length))


def _covariance(
    rec: pycolmap.Reconstruction,
    options: pycolmap.BundleAdjustmentOptions,
    config: pycolmap.BundleAdjustmentConfig,
    params: pycolmap.BACovarianceOptionsParams,
) -> pycolmap.BACovariance | None:
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(options, config, rec)
    cov_options = pycolmap.BACovarianceOptions()
    cov_options.params = params
    return pycolmap.estimate_ba_covariance(cov_options, rec, adjuster)


def _focal_pct(rec: pycolmap.Reconstruction, cov: pycolmap.BACovariance, variance: float) -> dict[int, float]:
    """Predicted RMS error of each camera's focal length(s), percent (the larger of fx, fy). A camera's
    covariance block lists its variable parameters in order, the constant principal point left out."""
    out = {}
    for camera_id, cam in rec.cameras.items():
        block = cov.get_other_params_cov(cam.params)
        if block is None:  # no registered frame uses this camera, or its intrinsics are constant
            continue
        constant = set(cam.principal_point_idxs())
        variable = [k for k in range(len(cam.params)) if k not in constant]
        if len(variable) != block.shape[0]:
            raise CovarianceError(f"camera {camera_id}: {block.shape[0]} variable intrinsics, expected {len(variable)}")
        shares = [
            np.sqrt(max(variance * float(block[variable.index(k), variable.index(k)]), 0.0)) / abs(float(cam.params[k]))
            for k in cam.focal_length_idxs()
        ]
        out[camera_id] = 100.0 * float(max(shares))
    return out
