"""Geometric features of one reconstructed clip, the inputs of the quality classifier.

:data:`FEATURE_SCHEMA` fixes the feature names, their order (the classifier's column order) and a
version; :func:`compute_features` maps a reconstruction (cameras, optional sparse points with tracks,
optional depths and valid masks, optional upstream statistics) to ``{name: float}`` with every schema
name present, NaN where a feature is not computable. Definitions: :data:`FEATURE_DOCS`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from classifiers.cloud import depth_points, point_features, visibility_by_projection
from classifiers.depthmaps import depth_features
from classifiers.trajectory import trajectory_features

__all__ = ["FEATURE_DOCS", "FEATURE_SCHEMA", "FeatureSchema", "SchemaMismatchError", "compute_features"]

#: name -> definition. The order is the classifier's column order.
FEATURE_DOCS: dict[str, str] = {
    "n_frames": "registered frames N",
    "smooth_trans": "mean |c[i+1] - 2c[i] + c[i-1]|^2 of camera centres / (mean step length)^2 (scale-free)",
    "smooth_rot": "mean |w[i] - w[i-1]|^2, deg^2, w[i] the rotation vector of the world-frame step R[i+1]^T R[i]",
    "step_cv": "std / mean of consecutive camera-centre distances",
    "step_max_ratio": "largest / median consecutive camera-centre distance",
    "rot_step_max_deg": "largest rotation between consecutive frames, degrees",
    "up_consistency": "length of the mean of the cameras' world-frame up vectors (-y axis); 1 = all parallel",
    "up_spread_deg": "mean angle of the up vectors to their mean direction, degrees",
    "traj_linearity": "PCA linearity (v1 - v2) / v1 of the camera centres",
    "fov_deg": "mean horizontal field of view 2 atan(W / 2 fx), W = 2 (cx + 0.5), degrees",
    "focal_change": "(max fx - min fx) / median fx",
    "n_points": "points used for the cloud features (sparse points, else back-projected depth samples)",
    "parallax_median_deg": "median over points of the largest angle two observing cameras subtend, degrees",
    "noise_fraction": "share of points whose mean 8-NN distance exceeds the global mean by > 2 std",
    "pca_linearity": "(v1 - v2) / v1 of the covariance eigenvalues of the noise-free points",
    "pca_planarity": "(v2 - v3) / v1",
    "pca_scattering": "v3 / v1",
    "baseline_ratio": "largest camera-centre distance / median camera-to-point distance",
    "track_length_mean": "mean observations per sparse point (sparse tracks only)",
    "reproj_error_mean": "mean reprojection error of sparse points, pixels (sparse tracks only)",
    "depth_completeness": "mean share of pixels with finite depth > 0",
    "valid_fraction": "mean share of pixels with valid depth and a true valid mask",
    "depth_reproj_relerr": "median relative depth disagreement of pixels reprojected into a frame ~N/10 later",
    "depth_reproj_inlier": "share of those reprojected pixels with relative disagreement < 0.05",
    "sfm_registered_ratio": "sfm stage: registered / input frames",
    "sfm_fov_deg": "sfm stage: field of view, degrees",
    "sfm_distortion_ratio": "sfm stage: distortion ratio",
    "sfm_reproj_error": "sfm stage: mean reprojection error, pixels",
    "sfm_track_length": "sfm stage: mean track length",
    "consistency_valid_fraction": "consistency stage: valid-pixel fraction",
}

#: Features taken from upstream manifest rows rather than computed from artifacts.
UPSTREAM_FEATURES = tuple(n for n in FEATURE_DOCS if n.startswith(("sfm_", "consistency_")))


class SchemaMismatchError(ValueError):
    """A model or a feature table was made with other feature names or another schema version."""


@dataclass(frozen=True)
class FeatureSchema:
    """Ordered feature names and a version; bump the version when any definition changes."""

    version: int  #: schema version, stored beside every model
    names: tuple[str, ...]  #: feature names in classifier column order

    def to_dict(self) -> dict[str, object]:
        return {"version": self.version, "names": list(self.names)}

    @classmethod
    def from_dict(cls, data: Mapping[str, object]) -> FeatureSchema:
        return cls(int(data["version"]), tuple(data["names"]))  # type: ignore[arg-type, call-overload]

    def check(self, other: FeatureSchema, what: str = "model") -> None:
        """Raise :class:`SchemaMismatchError` unless ``other`` equals this schema."""
        if other != self:
            missing = sorted(set(self.names) - set(other.names))
            extra = sorted(set(other.names) - set(self.names))
            raise SchemaMismatchError(
                f"{what} has feature schema v{other.version} ({len(other.names)} features; missing {missing}, "
                f"extra {extra}); this code expects v{self.version} with {len(self.names)} features"
            )

    def vector(self, features: Mapping[str, float | None]) -> np.ndarray:
        """(F,) float64 in schema order; missing or None -> NaN."""
        return np.array([np.nan if features.get(n) is None else float(features[n]) for n in self.names])  # type: ignore[arg-type]


FEATURE_SCHEMA = FeatureSchema(version=1, names=tuple(FEATURE_DOCS))


def compute_features(
    cam_from_worlds: np.ndarray,
    intrinsics: np.ndarray,
    *,
    points: np.ndarray | None = None,
    visibility: np.ndarray | None = None,
    track_lengths: Sequence[float] | None = None,
    reproj_errors: Sequence[float] | None = None,
    depths: np.ndarray | None = None,
    masks: np.ndarray | None = None,
    upstream: Mapping[str, float | None] | None = None,
) -> dict[str, float]:
    """All :data:`FEATURE_SCHEMA` features of one clip, NaN where not computable.

    ``cam_from_worlds`` (N, 3, 4) camera-from-world, OpenCV axes; ``intrinsics`` (N, 3, 3) pixels.
    ``points`` (M, 3) world-frame sparse points with ``visibility`` (M, N) bool (which frames observe
    each point), optional per-point ``track_lengths`` and ``reproj_errors`` (pixels). Without ``points``
    but with ``depths`` (N, H, W) z-depth (same scale as the translations; 0 = invalid), the cloud
    features use depth samples, their visibility found by projection and a depth test. ``masks``
    (N, H, W) bool, true = valid. ``upstream``: values for :data:`UPSTREAM_FEATURES` (None -> NaN).
    """
    poses = np.asarray(cam_from_worlds, dtype=np.float64)
    ks = np.asarray(intrinsics, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (3, 4) or ks.shape != (len(poses), 3, 3):
        raise ValueError(f"poses {poses.shape} / intrinsics {ks.shape}: expected (N, 3, 4) and (N, 3, 3)")
    out = dict.fromkeys(FEATURE_SCHEMA.names, float("nan"))
    out.update(trajectory_features(poses, ks))
    if points is None and depths is not None:
        points = depth_points(poses, ks, depths, masks)
        h, w = depths.shape[1:]
        visibility = visibility_by_projection(points, poses, ks, (w, h), np.where(np.isfinite(depths), depths, 0))
    if points is not None:
        out.update(point_features(points, poses, visibility, track_lengths, reproj_errors))
    if depths is not None:
        out.update(depth_features(poses, ks, depths, masks))
    for name, value in (upstream or {}).items():
        if name not in UPSTREAM_FEATURES:
            raise KeyError(f"{name!r} is not an upstream feature; known: {UPSTREAM_FEATURES}")
        out[name] = float("nan") if value is None else float(value)
    return {n: float(out[n]) for n in FEATURE_SCHEMA.names}
