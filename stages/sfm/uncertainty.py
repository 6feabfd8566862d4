"""How well a reconstruction's data pin its camera rotations down: the predicted RMS rotation error of each
frame, from the bundle adjustment's covariance.

A model built from few, short tracks can pass every residual-based check while some of its poses are only
loosely held. On sparse wide-baseline clips (``static-wide``: 60-250 points for 8 frames) models whose pair
errors reach 1-6 degrees, or where one frame seen by 12 points sits 160 degrees off, fit their observations
as well as the correct models do (0.1-0.15 px). What tells them apart is the curvature of the cost: the
correct models have every frame's rotation known to 0.18-0.6 degrees RMS, those others to 2.1-2.7 degrees.
A model that is wrong but firmly held scores as low as a right one: that is for the other checks.

Method (``pycolmap.estimate_ba_covariance``): the model's bundle-adjustment problem over every registered
frame and point, intrinsics variable when they were estimated (so their uncertainty reaches the poses),
with COLMAP's two-camera gauge: one frame's pose is constant (the reference) and one translation
coordinate of a second frame fixes the scale. The points are eliminated by the Schur complement; the
poses' covariance (tangent space, rotation first) is the inverse of the reduced camera matrix times the
noise variance. Ceres's quaternion tangent is half the rotation angle, so the rotation vector's covariance
is 4 times the tangent block's. The noise level is estimated robustly and corrected for the degrees of
freedom the fit used: sigma = median reprojection error / sqrt(2 ln 2) (the median norm of a 2-D Gaussian
error with sigma 1 per coordinate) * sqrt(residuals / (residuals - parameters)).

The value per frame is sqrt(trace) of its rotation covariance, degrees: the RMS angle of its rotation error
relative to the reference frame. Monte Carlo check (tests/test_sfm_uncertainty.py): on a synthetic model
with 1 px noise the prediction is within 20 % of the measured RMS error of every frame; on 15 noisy
copies of the temple model (16 frames, 0.1 px) within 17 %.

The translation direction is not included: its covariance, computed the same way, disagreed with the Monte
Carlo spread on the temple model by orders of magnitude (a near-null mode of the translations; its cause
was not found), and a check that cannot be trusted is worse than none.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pycolmap

from stages.sfm.refine import observation_residuals

#: median of the norm of a 2-D isotropic Gaussian with unit sigma per coordinate: sqrt(2 ln 2)
_RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))


class CovarianceError(RuntimeError):
    """The bundle-adjustment covariance could not be computed (a rank-deficient problem)."""


@dataclass(frozen=True)
class RotationUncertainty:
    """``rotation_deg[image_id]``: predicted RMS rotation error, degrees, of each registered frame relative to
    the reference frame ``reference`` (which has none); ``noise_px``: the estimated observation noise, pixels
    per coordinate."""

    reference: int
    noise_px: float
    rotation_deg: dict[int, float]

    def worst(self) -> float:
        """The largest value of any frame, degrees (0 for a model of one frame)."""
        return max([*self.rotation_deg.values(), 0.0])


def noise_sigma(rec: pycolmap.Reconstruction) -> float:
    """Observation noise, pixels per coordinate, from the median reprojection error (module doc)."""
    errors = observation_residuals(rec)[3]
    errors = errors[errors < 1e3]
    if errors.size == 0:
        return 0.0
    n_res = 2 * errors.size
    n_params = 3 * rec.num_points3D() + 6 * rec.num_reg_images() - 7
    dof = np.sqrt(n_res / max(n_res - n_params, 1))
    return float(np.median(errors)) / _RAYLEIGH_MEDIAN * float(dof)


def rotation_uncertainty(rec: pycolmap.Reconstruction, refine_intrinsics: bool = True) -> RotationUncertainty:
    """Rotation uncertainty of every registered frame of ``rec``, which is not changed (the covariance is
    evaluated at its current parameters; nothing is optimised). ``refine_intrinsics``: focal length and extra
    parameters are variables (estimated intrinsics), else constant (a given calibration). Raises
    :class:`CovarianceError` when the covariance cannot be computed."""
    config = pycolmap.BundleAdjustmentConfig()
    for image_id in rec.reg_image_ids():
        config.add_image(image_id)
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    options = pycolmap.BundleAdjustmentOptions()
    options.refine_focal_length = refine_intrinsics
    options.refine_extra_params = refine_intrinsics
    options.refine_principal_point = False
    options.print_summary = False
    adjuster = pycolmap.create_default_ceres_bundle_adjuster(options, config, rec)
    cov_options = pycolmap.BACovarianceOptions()
    cov_options.params = pycolmap.BACovarianceOptionsParams.POSES
    cov = pycolmap.estimate_ba_covariance(cov_options, rec, adjuster)
    if cov is None:
        raise CovarianceError("bundle-adjustment covariance not computable (rank-deficient problem)")
    blocks = {i: cov.get_cam_cov_from_world(i) for i in rec.reg_image_ids()}
    constant = [i for i, b in blocks.items() if b is None]
    if len(constant) != 1:
        raise CovarianceError(f"expected one constant reference pose, found {len(constant)}")
    variance = noise_sigma(rec) ** 2
    rotation = {}
    for image_id, block in blocks.items():
        if block is None:
            continue
        rot = 4.0 * variance * np.asarray(block, dtype=np.float64)[:3, :3]  # rotation vector = 2 x tangent
        rotation[image_id] = float(np.degrees(np.sqrt(max(float(np.trace(rot)), 0.0))))
    return RotationUncertainty(constant[0], float(np.sqrt(variance)), rotation)
