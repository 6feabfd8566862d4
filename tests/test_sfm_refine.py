"""The robust final refinement on pycolmap-synthesised models: outlying observations that a squared-loss
bundle adjustment absorbs (and is bent by) are dropped, the clean ones are kept, and the poses and focal
length come back closer to the truth than plain bundle adjustment brings them."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest

from stages.common.geometry import angle_between_deg, relative_pose, rotation_angle_deg
from stages.sfm import checks
from stages.sfm.refine import RefineParams, observation_residuals, refine

TRUE_F = 500.0


def _model(seed: int = 0) -> pycolmap.Reconstruction:
    pycolmap.set_random_seed(seed)
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs = 1
    o.num_cameras_per_rig = 1
    o.num_frames_per_rig = 10
    o.num_points3D = 600
    o.camera_width, o.camera_height = 640, 480
    o.camera_params = [TRUE_F, 320.0, 240.0, 0.0]
    o.num_points2D_without_point3D = 0
    return pycolmap.synthesize_dataset(o)


def _corrupt(rec: pycolmap.Reconstruction, noise_px: float, share: float, shift_px: float, seed: int = 0) -> set:
    """Gaussian noise on every observation, and a constant ``shift_px`` along +x on ``share`` of them (the
    systematic kind: a sliding corner); returns the (image id, keypoint index) of the shifted ones."""
    rng = np.random.default_rng(seed)
    shifted = set()
    for iid, im in rec.images.items():
        for k, p in enumerate(im.points2D):
            if not p.has_point3D():
                continue
            xy = np.array(p.xy) + rng.normal(scale=noise_px, size=2)
            if rng.random() < share:
                xy[0] += shift_px
                shifted.add((iid, k))
            p.xy = xy
    return shifted


def _pose_errors(rec: pycolmap.Reconstruction, gt: pycolmap.Reconstruction) -> tuple[float, float]:
    """Largest relative rotation error and translation-direction error (degrees) over all frame pairs."""
    ids = sorted(gt.images)
    rot, tra = [], []
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            p = relative_pose(checks.cam_from_world(rec.images[ids[a]]), checks.cam_from_world(rec.images[ids[b]]))
            g = relative_pose(checks.cam_from_world(gt.images[ids[a]]), checks.cam_from_world(gt.images[ids[b]]))
            rot.append(float(rotation_angle_deg(p[:, :3] @ g[:, :3].T)))
            tra.append(float(angle_between_deg(p[:, 3], g[:, 3])))
    return max(rot), max(tra)


def _plain_ba(rec: pycolmap.Reconstruction) -> None:
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_principal_point = False
    opts.print_summary = False
    pycolmap.bundle_adjustment(rec, opts)


@pytest.fixture(scope="module")
def corrupted():
    gt = _model()
    noisy = pycolmap.Reconstruction(gt)
    shifted = _corrupt(noisy, noise_px=0.15, share=0.04, shift_px=2.5)
    return gt, noisy, shifted


def test_residuals_are_zero_on_the_exact_model_and_list_every_observation():
    gt = _model()
    pids, iids, kidx, err = observation_residuals(gt)
    assert len(err) == gt.compute_num_observations()
    assert np.max(err) < 1e-6
    for pid, iid, k in zip(pids[:50], iids[:50], kidx[:50], strict=True):
        assert gt.images[int(iid)].points2D[int(k)].point3D_id == pid


def test_refinement_drops_the_outliers_and_beats_plain_bundle_adjustment(corrupted):
    gt, noisy, shifted = corrupted
    plain = pycolmap.Reconstruction(noisy)
    _plain_ba(plain)
    robust = pycolmap.Reconstruction(noisy)
    n_obs = robust.compute_num_observations()
    report = refine(robust, RefineParams())
    kept = {(iid, k) for iid, im in robust.images.items() for k, p in enumerate(im.points2D) if p.has_point3D()}
    clean = n_obs - len(shifted)
    # 2.5 px outliers against 0.15 px noise: (nearly) all dropped, (nearly) no clean observation lost
    assert len(shifted - kept) >= 0.95 * len(shifted)
    assert report.n_dropped <= len(shifted) + 0.02 * clean
    assert report.n_deregistered == 0 and robust.num_reg_images() == gt.num_reg_images()
    assert report.scale_px == pytest.approx(np.median(observation_residuals(noisy)[3]), rel=1e-9)
    assert report.median_error_px < 0.25
    rot_p, tra_p = _pose_errors(plain, gt)
    rot_r, tra_r = _pose_errors(robust, gt)
    f_plain = next(iter(plain.cameras.values())).focal_length
    f_robust = next(iter(robust.cameras.values())).focal_length
    # plain BA is bent by the shifted share; the refined model is as good as the clean noise allows
    assert rot_r < 0.6 * rot_p and tra_r < 0.6 * tra_p
    assert rot_r < 0.05 and tra_r < 0.2
    assert abs(f_robust - TRUE_F) < 0.5 * abs(f_plain - TRUE_F)
    assert abs(f_robust - TRUE_F) < 0.003 * TRUE_F


def test_clean_data_lose_nothing_and_rounds_zero_is_a_no_op(corrupted):
    gt = _model()
    clean = pycolmap.Reconstruction(gt)
    _corrupt(clean, noise_px=0.15, share=0.0, shift_px=0.0, seed=1)
    before = clean.compute_num_observations()
    report = refine(clean, RefineParams())
    # 6 median errors of 2-D Gaussian noise lies at ~5.1 sigma: almost nothing is beyond it
    assert report.n_dropped < 0.001 * before
    off = pycolmap.Reconstruction(corrupted[1])
    params = [c.params.copy() for c in off.cameras.values()]
    report = refine(off, RefineParams(rounds=0))
    assert report.n_dropped == 0 and off.compute_num_observations() == corrupted[1].compute_num_observations()
    np.testing.assert_array_equal(next(iter(off.cameras.values())).params, params[0])


def test_a_frame_left_without_observations_is_deregistered():
    rec = _model()
    _corrupt(rec, noise_px=0.1, share=0.0, shift_px=0.0)
    victim = sorted(rec.images)[3]
    im = rec.images[victim]
    for p in im.points2D:  # every observation of one frame is 5 px off
        if p.has_point3D():
            p.xy = np.array(p.xy) + np.array([5.0, 5.0])
    report = refine(rec, RefineParams(min_frame_observations=15))
    assert report.n_deregistered == 1
    assert victim not in set(rec.reg_image_ids())
    assert rec.num_reg_images() == 9
    # the model keeps the frame's image without a pose: every check must read registered frames only
    assert rec.exists_image(victim) and not rec.images[victim].has_pose
    assert checks.median_parallax_deg(rec) > 1.0
    assert checks.mapper_agreement(rec, _model()) == pytest.approx(1.0)


def test_a_frame_registered_on_few_clean_observations_keeps_its_pose():
    """The global mapper registers frames on as few as 12 observations; the refinement must not take a
    frame it leaves intact below its own minimum."""
    rec = _model()
    _corrupt(rec, noise_px=0.1, share=0.0, shift_px=0.0)
    few = sorted(rec.images)[5]
    observed = [k for k, p in enumerate(rec.images[few].points2D) if p.has_point3D()]
    for k in observed[10:]:
        rec.delete_observation(few, k)
    assert rec.images[few].num_points3D == 10
    report = refine(rec, RefineParams(min_frame_observations=15))
    assert report.n_deregistered == 0 and rec.images[few].has_pose
    assert rec.images[few].num_points3D >= 9


def _state(rec: pycolmap.Reconstruction) -> np.ndarray:
    """Every pose, camera parameter and point position of ``rec``, in id order, as one vector."""
    poses = [np.ravel(rec.images[i].cam_from_world().matrix()) for i in sorted(rec.reg_image_ids())]
    cams = [np.asarray(c.params) for _, c in sorted(rec.cameras.items())]
    points = [rec.points3D[p].xyz for p in sorted(rec.point3D_ids())]
    return np.concatenate([*poses, *cams, *points])


def test_one_thread_refines_and_measures_bit_for_bit_alike():
    """Above 50,000 residuals Ceres runs multi-threaded, and two threads sum the reduced camera system in a
    varying order (fox's models differed between runs of the same matches, although the mapper ran on one
    thread, because these adjustments took Ceres's default of every core). On one thread, two runs of the
    refinement, the focal-sensitivity check and the pose uncertainty give identical bits."""
    pycolmap.set_random_seed(0)
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs, o.num_cameras_per_rig, o.num_frames_per_rig = 1, 1, 12
    o.num_points3D = 2500
    o.camera_width, o.camera_height = 640, 480
    o.camera_params = [TRUE_F, 320.0, 240.0, 0.0]
    o.num_points2D_without_point3D = 0
    base = pycolmap.synthesize_dataset(o)
    _corrupt(base, noise_px=0.3, share=0.04, shift_px=2.5)
    assert 2 * base.compute_num_observations() > 50_000  # the multi-threaded regime
    runs = []
    for _ in range(2):
        rec = pycolmap.Reconstruction(base)
        refine(rec, RefineParams(num_threads=1))
        values = (
            checks.focal_sensitivity(rec, num_threads=1),
            *checks.uncertainty_values(rec, True, num_threads=1).values(),
        )
        runs.append((_state(rec), values))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    assert runs[0][1] == runs[1][1]
    assert runs[0][1][0] > 1.5  # a determined focal length: the adjustments did run
