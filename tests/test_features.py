"""Geometric features on exact synthetic scenes and hand-built geometry: each feature moves the right
way under the corruption it is meant to detect."""

from __future__ import annotations

import math

import numpy as np
import pytest

from annotate.synth.clip import render_preset
from classifiers.cloud import noise_fraction, parallax_median_deg
from classifiers.features import FEATURE_SCHEMA, FeatureSchema, SchemaMismatchError, compute_features
from classifiers.perturb import Perturbation, apply_perturbation
from classifiers.trajectory import pca_shape
from stages.quality.schema import QUALITY_FEATURES


@pytest.fixture(scope="module")
def orbit():
    return render_preset("static-orbit", seed=0, n_frames=16, size=(64, 48)).to_scene()


def _features(scene, p: Perturbation | None = None, seed: int = 0):
    poses, depths = scene.cam_from_worlds, scene.depths
    if p is not None:
        poses, depths = apply_perturbation(poses, depths, p, np.random.default_rng(seed))
    return compute_features(poses, scene.intrinsics, depths=depths)


def _yaw_cameras(n: int, roll_deg: float = 0.0, seed: int = 0) -> np.ndarray:
    """Level cameras on a circle of radius 4 looking at the origin (world z up), optional random roll."""
    rng = np.random.default_rng(seed)
    poses = []
    for a in np.linspace(0, np.pi / 2, n):
        c = np.array([4 * np.cos(a), 4 * np.sin(a), 0.0])
        z = -c / np.linalg.norm(c)
        x = np.cross(z, [0.0, 0.0, 1.0])
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        r = np.stack([x, y, z])
        th = np.radians(rng.uniform(-roll_deg, roll_deg))
        roll = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
        r = roll @ r
        poses.append(np.concatenate([r, (-r @ c)[:, None]], axis=1))
    return np.stack(poses)


K = np.array([[50.0, 0, 31.5], [0, 50.0, 23.5], [0, 0, 1]])


def test_schema_matches_manifest_and_every_value_is_float(orbit):
    assert FEATURE_SCHEMA.names == QUALITY_FEATURES
    f = _features(orbit)
    assert list(f) == list(FEATURE_SCHEMA.names)
    assert all(isinstance(v, float) for v in f.values())
    # upstream statistics are NaN unless given; track features need sparse tracks
    assert math.isnan(f["sfm_registered_ratio"]) and math.isnan(f["track_length_mean"])
    assert f["n_frames"] == 16.0


def test_not_computable_is_nan_and_bad_shapes_raise():
    poses = _yaw_cameras(2)
    f = compute_features(poses, np.stack([K, K]))
    assert math.isnan(f["smooth_trans"]) and math.isnan(f["depth_completeness"]) and math.isnan(f["n_points"])
    assert f["rot_step_max_deg"] == pytest.approx(90.0, abs=1e-6)
    with pytest.raises(ValueError):
        compute_features(poses[:, :, :3], np.stack([K, K]))
    with pytest.raises(KeyError):
        compute_features(poses, np.stack([K, K]), upstream={"sfm_typo": 1.0})


def test_schema_check_raises_typed_error():
    FEATURE_SCHEMA.check(FeatureSchema.from_dict(FEATURE_SCHEMA.to_dict()))
    with pytest.raises(SchemaMismatchError, match="missing"):
        FEATURE_SCHEMA.check(FeatureSchema(1, FEATURE_SCHEMA.names[:-1]))
    with pytest.raises(SchemaMismatchError):
        FEATURE_SCHEMA.check(FeatureSchema(2, FEATURE_SCHEMA.names))


def test_smoothness_orbit_vs_jitter(orbit):
    clean = _features(orbit)
    jitter = _features(orbit, Perturbation(trans_noise=0.5))
    shaky = _features(orbit, Perturbation(rot_noise_deg=2.0))
    assert clean["smooth_trans"] < 0.05  # a 16-frame orbit: |acc|^2 / step^2 = (2 sin(dθ/2))^2 ≈ 0.02
    assert jitter["smooth_trans"] > 1.0
    assert clean["smooth_rot"] < 0.2  # deg^2: constant angular velocity
    assert shaky["smooth_rot"] > 20.0
    assert clean["step_cv"] < 0.01 and jitter["step_cv"] > 0.2


def test_up_vector_consistency_level_vs_rolled():
    ks = np.stack([K] * 12)
    level = compute_features(_yaw_cameras(12), ks)
    rolled = compute_features(_yaw_cameras(12, roll_deg=90.0, seed=1), ks)
    assert level["up_consistency"] == pytest.approx(1.0, abs=1e-9)
    assert level["up_spread_deg"] == pytest.approx(0.0, abs=1e-5)
    assert rolled["up_consistency"] < 0.85 and rolled["up_spread_deg"] > 25.0


def test_pca_shape_plane_line_blob():
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)]
    line = np.c_[np.linspace(-5, 5, 500), 0.01 * rng.normal(size=(500, 2))]
    blob = rng.normal(size=(3000, 3))
    lin, pla, sca = pca_shape(plane)
    assert pla == pytest.approx(1.0, abs=0.1) and sca == pytest.approx(0.0, abs=1e-12)
    assert pca_shape(line)[0] == pytest.approx(1.0, abs=1e-3)
    assert pca_shape(blob)[2] > 0.85
    assert lin + pla + sca == pytest.approx(1.0)


def test_parallax_exact_and_rotation_only(orbit):
    # one point at the origin seen from (±1, 0, 1): the rays subtend exactly 90 degrees
    centers = np.array([[1.0, 0, 1], [-1.0, 0, 1], [0.0, 0, 5]])
    vis = np.array([[True, True, False]])
    assert parallax_median_deg(np.zeros((1, 3)), centers, vis) == pytest.approx(90.0, abs=1e-9)
    rot = render_preset("rotation-only", seed=0, n_frames=16, size=(64, 48)).to_scene()
    f_rot, f_orbit = _features(rot), _features(orbit)
    assert f_rot["parallax_median_deg"] < 0.5 and f_rot["baseline_ratio"] < 0.01
    assert f_orbit["parallax_median_deg"] > 20.0 and f_orbit["baseline_ratio"] > 0.5


def test_noise_fraction_counts_outliers():
    rng = np.random.default_rng(0)
    clean = np.c_[rng.uniform(-1, 1, (1900, 2)), np.zeros(1900)]
    outliers = rng.uniform(-1, 1, (100, 3)) + np.array([0, 0, 3.0])
    frac_clean, _ = noise_fraction(clean)
    frac, inlier = noise_fraction(np.concatenate([clean, outliers]))
    assert frac_clean < 0.05
    assert 0.04 < frac < 0.07  # the 5 % floaters
    assert inlier[1900:].mean() < 0.1


def test_depth_features_detect_noise_holes_and_scale_drift(orbit):
    clean = _features(orbit)
    noisy = _features(orbit, Perturbation(depth_noise=0.1))
    holes = _features(orbit, Perturbation(depth_holes=0.5))
    drift = _features(orbit, Perturbation(scale_drift=0.5))
    assert clean["depth_reproj_relerr"] < 0.01
    assert noisy["depth_reproj_relerr"] > 0.08 and noisy["depth_reproj_inlier"] < clean["depth_reproj_inlier"] - 0.3
    assert drift["depth_reproj_relerr"] > 4 * clean["depth_reproj_relerr"]
    assert holes["depth_completeness"] == pytest.approx(0.5 * clean["depth_completeness"], abs=0.08)
    masks = orbit.depths > 0
    masks[:, :, : masks.shape[2] // 2] = False
    f = compute_features(orbit.cam_from_worlds, orbit.intrinsics, depths=orbit.depths, masks=masks)
    assert f["valid_fraction"] == pytest.approx(0.5 * clean["depth_completeness"], abs=0.08)
