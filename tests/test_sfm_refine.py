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


def _orbit(k1: float, noise_px: float = 0.15, seed: int = 0) -> pycolmap.Reconstruction:
    """12 frames on a 40-degree arc about a slab of 1,500 points that fills every 640 x 480 view (observations
    out to the corners), seen through a SIMPLE_RADIAL lens with distortion ``k1`` (true focal 500 px); the
    observations carry ``noise_px`` of Gaussian noise and the model starts at the truth, but with the focal
    length 2 % long and no distortion."""
    rng = np.random.default_rng(seed)
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=640, height=480, params=[TRUE_F, 320.0, 240.0, k1], camera_id=1)
    rec.add_camera_with_trivial_rig(cam)
    xyz = np.c_[rng.uniform(-9, 9, 1500), rng.uniform(-7, 7, 1500), rng.uniform(8, 12, 1500)]
    seen: list[dict[int, int]] = []
    for f in range(12):
        a = np.radians(40.0 * (f / 11 - 0.5))
        r = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
        t = -r @ np.array([10 * np.sin(a), 0.0, 10 - 10 * np.cos(a)])  # on a circle about (0, 0, 10)
        xc = xyz @ r.T + t
        uv = np.asarray(cam.img_from_cam(xc)).reshape(-1, 2)
        inside = np.flatnonzero((uv[:, 0] >= 0) & (uv[:, 0] < 640) & (uv[:, 1] >= 0) & (uv[:, 1] < 480))
        noisy = uv[inside] + rng.normal(scale=noise_px, size=(len(inside), 2))
        image = pycolmap.Image(name=f"{f:05d}.png", keypoints=noisy, camera_id=1, image_id=f + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(r), t))
        seen.append({int(p): q for q, p in enumerate(inside)})
    for p in range(len(xyz)):
        elements = [(f + 1, seen[f][p]) for f in range(12) if p in seen[f]]
        if len(elements) >= 2:
            track = pycolmap.Track()
            for image_id, point2d in elements:
                track.add_element(image_id, point2d)
            rec.add_point3D(xyz[p], track)
    start = rec.cameras[1]
    start.params = [1.02 * TRUE_F, 320.0, 240.0, 0.0]
    return rec


def test_distortion_the_frames_do_not_need_is_set_to_zero():
    """A pinhole lens: the distortion term buys nothing (measured gain 0.00 %), so the model keeps k1 = 0 and
    says so; with the test off the same data fit a spurious k1."""
    rec = _orbit(0.0)
    report = refine(rec, RefineParams())
    assert not report.distortion_kept and abs(report.distortion_gain) < 0.005
    assert rec.cameras[1].params[3] == 0.0
    assert rec.cameras[1].params[0] == pytest.approx(TRUE_F, rel=0.005)
    free = _orbit(0.0)
    report = refine(free, RefineParams(distortion_min_gain=0.0))
    assert report.distortion_kept and np.isnan(report.distortion_gain)
    assert free.cameras[1].params[3] != 0.0


def test_distortion_the_frames_see_is_kept_and_estimated():
    """k1 = 0.03 moves the corners by 7.7 px: without it the robust cost rises by far more than the 2 %
    bound (measured 10.7 %), so the distortion is kept, near its true value, with the focal length."""
    rec = _orbit(0.03)
    report = refine(rec, RefineParams())
    assert report.distortion_kept and report.distortion_gain > 0.05
    f, _, _, k1 = rec.cameras[1].params
    assert k1 == pytest.approx(0.03, rel=0.15)
    assert f == pytest.approx(TRUE_F, rel=0.005)
    assert report.median_error_px < 0.25
