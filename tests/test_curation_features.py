"""vggt-omega's 38 curation features on scenes whose answers are known by construction."""

from __future__ import annotations

import numpy as np
import pytest

from classifiers.curation_features import CURATION_FEATURE_NAMES, CurationInputError, curation_features
from classifiers.curation_shape import dominant_planes, voxel_downsample

W, H, F = 64, 48, 50.0


def _wall_scene(n: int = 6, step: float = 0.2, depth: float = 4.0):
    """``n`` identical fronto-parallel cameras (identity rotation) stepping ``step`` along x in front of
    the plane z = ``depth``; intrinsics with pixel centres at +0.5, a centred camera."""
    k = np.array([[F, 0, W / 2], [0, F, H / 2], [0, 0, 1.0]])
    cams = np.zeros((n, 3, 4))
    cams[:, :, :3] = np.eye(3)
    cams[:, 0, 3] = -step * np.arange(n)  # camera centre x = step * i
    rng = np.random.default_rng(0)
    images = [rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for _ in range(n)]
    depths = [np.full((H, W), depth, np.float32) for _ in range(n)]
    return images, depths, cams, np.repeat(k[None], n, axis=0)


def test_plane_scene_known_answers() -> None:
    images, depths, cams, ks = _wall_scene()
    f = curation_features(images, depths, cams, ks)
    assert list(f) == list(CURATION_FEATURE_NAMES) and len(f) == 38
    assert all(np.isfinite(v) for v in f.values())
    assert f["Depth_Map_Completeness_value"] == 1.0 and f["Depth_Map_Completeness_Minimum_value"] == 1.0
    assert f["Depth_Map_Coeff_of_Variation_value"] == 0.0  # constant depth
    assert f["Frame_Dimension_Statistics_value"] == W and f["Focal_Length_Statistics_value"] == F / W
    assert f["Dominant_Plane_Coverage_value"] == 1.0  # every point lies on the wall
    assert f["Surface_Normal_Consistency_value"] > 0.999  # one normal everywhere
    assert f["Camera_UpVector_Consistency_value"] == 0.0 and f["UpVector_Angular_Velocity_Max_value"] == 0.0
    assert f["Total_Rotational_Motion_value"] == 0.0
    # neighbours within a quarter of the 1 m path: the ends have 1 of 5, the inner four cameras 2 of 5
    assert f["View_Overlap__Covisibility_Score_value"] == pytest.approx((2 * 1 + 4 * 2) / 30)
    # a straight, evenly spaced path: no acceleration, baseline = step in units of the cloud's mean radius
    assert f["Trajectory_Translational_Acceleration_Max_value"] < 1e-20
    assert f["Trajectory_Baseline_value"] == pytest.approx(0.2 * f["Normalization_Scale_Factor_value"], rel=1e-9)
    assert f["Trajectory_Aspect_Ratio_value"] == 1e9  # one-dimensional path: second eigenvalue 0
    assert f["Free_Space_Violation_Score_value"] == 0.0  # nothing between the cameras and the wall
    # the farthest two cameras seeing a wall point subtend at most the path's length at 4 m
    assert 0 < f["Parallax_Angle_Analysis_value"] <= np.degrees(2 * np.arctan(0.5 / 4.0)) + 1e-9


def test_same_seed_same_values_and_seed_matters() -> None:
    scene = _wall_scene()
    a, b = curation_features(*scene, seed=3), curation_features(*scene, seed=3)
    assert a == b
    assert curation_features(*scene, seed=4, max_points=500) != curation_features(*scene, seed=3, max_points=500)


def test_bad_scenes_raise() -> None:
    images, depths, cams, ks = _wall_scene(n=3)
    with pytest.raises(CurationInputError, match="at least 4"):
        curation_features(images, depths, cams, ks)
    images, depths, cams, ks = _wall_scene()
    with pytest.raises(CurationInputError, match="valid depth"):
        curation_features(images, [np.zeros_like(d) for d in depths], cams, ks)


def test_planes_and_voxels_by_hand() -> None:
    rng = np.random.default_rng(1)
    floor = np.column_stack([rng.uniform(-1, 1, (600, 2)), np.zeros(600)])
    wall = np.column_stack([rng.uniform(-1, 1, 400), np.full(400, 1.5), rng.uniform(0.1, 1, 400)])
    largest, total = dominant_planes(np.concatenate([floor, wall]), np.random.default_rng(0))
    assert largest == pytest.approx(0.6) and total == pytest.approx(1.0)
    pts = np.array([[0.01, 0.01, 0.01], [0.02, 0.02, 0.02], [0.32, 0.0, 0.0], [0.35, 0.0, 0.0]])
    assert np.array_equal(voxel_downsample(pts, 0.1), pts[[0, 2]])
