"""The rotation-uncertainty check (stages.sfm.uncertainty): predictions against Monte Carlo errors, a loosely
held frame, and the wrong sparse model it stops."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pycolmap
import pytest

from stages.common.geometry import angle_between_deg, relative_pose, rotation_angle_deg
from stages.sfm import checks
from stages.sfm.uncertainty import CovarianceError, noise_sigma, pose_uncertainty


def _model(n_frames: int = 8, n_points: int = 80, seed: int = 0) -> pycolmap.Reconstruction:
    """A pycolmap-synthesised model (640 x 480, f = 500 px, k1 = 0.02), exact observations."""
    from test_sfm import _synthetic

    return _synthetic(n_frames=n_frames, n_points=n_points, seed=seed)[0]


def _adjust(rec: pycolmap.Reconstruction) -> None:
    """Bundle-adjust ``rec`` in place: focal length and distortion free, principal point fixed."""
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_principal_point = False
    opts.print_summary = False
    pycolmap.bundle_adjustment(rec, opts)


def _noisy_adjusted(gt: pycolmap.Reconstruction, noise_px: float, rng: np.random.Generator) -> pycolmap.Reconstruction:
    rec = pycolmap.Reconstruction(gt)
    for im in rec.images.values():
        for p in im.points2D:
            if p.has_point3D():
                p.xy = np.asarray(p.xy) + rng.normal(scale=noise_px, size=2)
    _adjust(rec)
    return rec


def test_predicted_pose_errors_match_monte_carlo_errors():
    """30 noisy copies of one synthetic model (8 frames, 80 points, 1 px), each bundle-adjusted with its
    focal length free: every frame's predicted RMS rotation and translation-direction errors (relative to
    the reference frame; the scale-fixing frame included) are within 20 % of the RMS errors measured over
    the copies, and the noise estimate is within 5 % of 1 px."""
    gt = _model()
    rng = np.random.default_rng(0)
    errors: dict[tuple[str, int], list[float]] = {}
    predicted: dict[tuple[str, int], list[float]] = {}
    noise = []
    for _ in range(30):
        rec = _noisy_adjusted(gt, 1.0, rng)
        u = pose_uncertainty(rec, refine_intrinsics=True)
        noise.append(u.noise_px)
        ref = checks.cam_from_world(rec.images[u.reference])
        ref_gt = checks.cam_from_world(gt.images[u.reference])
        for image_id in u.rotation_deg:
            p = relative_pose(ref, checks.cam_from_world(rec.images[image_id]))
            g = relative_pose(ref_gt, checks.cam_from_world(gt.images[image_id]))
            errors.setdefault(("rotation", image_id), []).append(float(rotation_angle_deg(p[:, :3] @ g[:, :3].T)))
            predicted.setdefault(("rotation", image_id), []).append(u.rotation_deg[image_id])
            if image_id in u.direction_deg:
                errors.setdefault(("direction", image_id), []).append(float(angle_between_deg(p[:, 3], g[:, 3])))
                predicted.setdefault(("direction", image_id), []).append(u.direction_deg[image_id])
    assert np.mean(noise) == pytest.approx(1.0, rel=0.05)
    assert sum(k[0] == "rotation" for k in errors) == 7  # every frame but the reference
    assert sum(k[0] == "direction" for k in errors) == 7
    for key, errs in errors.items():
        measured = float(np.sqrt(np.mean(np.square(errs))))
        assert 0.05 < measured < 2.0, key  # a regime where the test means something
        assert float(np.mean(predicted[key])) == pytest.approx(measured, rel=0.2), key


def test_predicted_focal_error_matches_monte_carlo_errors():
    """40 noisy copies of a synthetic model (8 frames, 400 points, 1 px, k1 free): the predicted RMS error
    of the focal length, percent, is within 20 % of the RMS error measured over the copies. With far fewer
    points the prediction falls short: k1 is then loosely held, where the cost is not quadratic."""
    gt = _model(n_points=400)
    (camera_id,) = gt.cameras
    true_f = gt.cameras[camera_id].focal_length
    rng = np.random.default_rng(0)
    errors, predicted = [], []
    for _ in range(40):
        rec = _noisy_adjusted(gt, 1.0, rng)
        u = pose_uncertainty(rec, refine_intrinsics=True)
        errors.append(100 * (rec.cameras[camera_id].focal_length / true_f - 1))
        predicted.append(u.focal_pct[camera_id])
    measured = float(np.sqrt(np.mean(np.square(errors))))
    assert 0.1 < measured < 1.0  # the focal length is free and noise moves it
    assert float(np.mean(predicted)) == pytest.approx(measured, rel=0.2)
    assert not pose_uncertainty(rec, refine_intrinsics=False).focal_pct  # given intrinsics: nothing to predict


def _forward_model(rotate_deg: float, n_frames: int = 8, n_points: int = 400, seed: int = 0) -> pycolmap.Reconstruction:
    """Frames 0.3 apart along the optical axis, turning by ``rotate_deg`` about the vertical axis in all;
    points 6-14 ahead; 0.5 px noise; bundle-adjusted with the focal length (true 500 px) and k1 free."""
    rng = np.random.default_rng(seed)
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=640, height=480, params=[500.0, 320.0, 240.0, 0.0], camera_id=1)
    rec.add_camera_with_trivial_rig(cam)
    xyz = np.c_[rng.uniform(-4, 4, n_points), rng.uniform(-3, 3, n_points), rng.uniform(6, 14, n_points)]
    for k in range(n_frames):
        a = np.radians(rotate_deg * k / (n_frames - 1))
        r = np.array([[np.cos(a), 0.0, np.sin(a)], [0.0, 1.0, 0.0], [-np.sin(a), 0.0, np.cos(a)]])
        t = -r @ np.array([0.0, 0.0, 0.3 * k])
        uv = np.asarray(cam.img_from_cam(xyz @ r.T + t)).reshape(-1, 2) + rng.normal(scale=0.5, size=(n_points, 2))
        image = pycolmap.Image(name=f"{k:05d}.png", keypoints=uv, camera_id=1, image_id=k + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(pycolmap.Rotation3d(r), t))
    for p in range(n_points):
        track = pycolmap.Track()
        for k in range(n_frames):
            track.add_element(k + 1, p)
        rec.add_point3D(xyz[p], track)
    _adjust(rec)
    return rec


def test_forward_motion_leaves_the_focal_length_undetermined():
    """Straight-ahead motion: focal length and depth trade off, and the predicted focal error is tens of
    percent, and rejected. Turning by 10 degrees over the clip brings it under the 3 % bound (the
    focal-sensitivity check rejects that clip), by 30 degrees well under it."""
    values = {deg: checks.uncertainty_values(_forward_model(deg), True)["focal_uncertainty_pct"] for deg in (0, 10, 30)}
    assert values[0] > 20.0
    assert 1.0 < values[10] < 3.0
    assert values[30] < 0.3
    assert checks.first_failure({"focal_uncertainty_pct": values[0]}, checks.Thresholds()) == (
        "focal_uncertainty_pct",
        values[0],
    )
    assert checks.first_failure({"focal_uncertainty_pct": values[30]}, checks.Thresholds()) is None


def test_a_frame_held_by_few_points_is_flagged_and_the_others_are_not():
    """Delete all but 8 of one frame's observations, those nearest the image centre: its predicted rotation error rises past the check's
    1 degree, while the well-observed frames stay far below it; first_failure names the check."""
    rec = _noisy_adjusted(_model(n_points=300), 0.5, np.random.default_rng(1))
    before = pose_uncertainty(rec).rotation_deg
    victim = max(i for i in rec.reg_image_ids() if i in before)
    # keep the 8 observations nearest the image centre: a frame that sees only a small patch of the scene
    points = rec.images[victim].points2D
    observed = [k for k, p in enumerate(points) if p.has_point3D()]
    observed.sort(key=lambda k: float(np.linalg.norm(np.asarray(points[k].xy) - [320.0, 240.0])))
    for k in observed[8:]:
        rec.delete_observation(victim, k)
    after = pose_uncertainty(rec).rotation_deg
    assert before[victim] < 0.3
    assert after[victim] > 1.0 and after[victim] > 5 * before[victim]
    others = [v for i, v in after.items() if i != victim]
    assert max(others) < 0.3
    value = checks.uncertainty_values(rec, True)["rotation_uncertainty_deg"]
    assert value == pytest.approx(after[victim])
    assert checks.first_failure({"rotation_uncertainty_deg": value}, checks.Thresholds()) == (
        "rotation_uncertainty_deg",
        value,
    )
    # off: the check is skipped, even for an infinite value
    off = checks.Thresholds(max_rotation_uncertainty_deg=None)
    assert checks.first_failure({"rotation_uncertainty_deg": float("inf")}, off) is None


def _split(rec: pycolmap.Reconstruction) -> None:
    """Split ``rec`` into frames {1..4} and {4..8} that share only frame 4: each point keeps the observations
    of one group (points left with fewer than two are deleted)."""
    ids = sorted(rec.reg_image_ids())
    first, second = set(ids[:4]), set(ids[3:])
    doomed = []
    for k, point_id in enumerate(sorted(rec.points3D)):
        drop = second - first if k % 2 else first - second
        track = [(e.image_id, e.point2D_idx) for e in rec.points3D[point_id].track.elements]
        gone = [obs for obs in track if obs[0] in drop]
        if len(track) - len(gone) >= 2:
            doomed += gone
        else:
            rec.delete_point3D(point_id)
    for image_id, idx in doomed:
        rec.delete_observation(image_id, idx)


def test_two_groups_joined_through_one_frame_are_not_trusted():
    """Two groups of frames that share only one frame: scaling the second group about that frame's centre
    changes no reprojection, so the translation directions across the groups are undetermined (the temple
    ring's model: its halves meet in frame 8 only, and its cross-half pairs were up to 13 deg off; its
    covariance came out finite, 547 deg). Here the covariance does not exist at all, and the check reads
    infinity; the unsplit model is held to 0.3 deg."""
    base = _noisy_adjusted(_model(n_points=400), 0.5, np.random.default_rng(3))
    held = checks.uncertainty_values(base, True)
    assert max(held["rotation_uncertainty_deg"], held["direction_uncertainty_deg"]) < 0.3
    rec = pycolmap.Reconstruction(base)
    _split(rec)
    with pytest.raises(CovarianceError):
        pose_uncertainty(rec)
    split = checks.uncertainty_values(rec, True)
    rotation, direction = split["rotation_uncertainty_deg"], split["direction_uncertainty_deg"]
    assert rotation == direction == split["focal_uncertainty_pct"] == float("inf")
    assert checks.first_failure({"rotation_uncertainty_deg": rotation}, checks.Thresholds())[0] == (
        "rotation_uncertainty_deg"
    )
    off = checks.Thresholds(max_rotation_uncertainty_deg=None)
    assert checks.first_failure({"direction_uncertainty_deg": direction}, off)[0] == "direction_uncertainty_deg"


def test_noise_estimate_corrects_for_the_fit_and_unknown_covariance_is_infinite(monkeypatch):
    rec = _noisy_adjusted(_model(n_points=300), 0.7, np.random.default_rng(2))
    assert noise_sigma(rec) == pytest.approx(0.7, rel=0.08)

    def fail(*args, **kwargs):
        raise CovarianceError("rank-deficient")

    monkeypatch.setattr(checks, "pose_uncertainty", fail)
    assert checks.uncertainty_values(rec, True) == dict.fromkeys(
        ("rotation_uncertainty_deg", "direction_uncertainty_deg", "focal_uncertainty_pct"), float("inf")
    )
    assert checks.uncertainty_values(rec, False) == dict.fromkeys(
        ("rotation_uncertainty_deg", "direction_uncertainty_deg"), float("inf")
    )
    assert checks.first_failure({"rotation_uncertainty_deg": float("inf")}, checks.Thresholds())[0] == (
        "rotation_uncertainty_deg"
    )


def test_sparse_model_with_one_frame_flipped_is_rejected_by_each_new_check(tmp_path: Path):
    """static-wide, seed 1, SIFT on 2x-upsampled frames: the global mapper places frame 7 (12 points) 160 deg
    off, and its model passes registration, reprojection, pair consistency and mapper agreement (the
    incremental witness did not register frame 7). With the uncertainty and coverage checks off the stage
    accepts it (the provocation holds); each of them alone rejects it: its rotation uncertainty, its
    direction uncertainty, or the witness's coverage (off by default). Right static-wide models score well
    under the 1 degree bounds (docs/benchmarks.md)."""
    from test_sfm import _eval, _run

    from annotate.synth.writer import synth_clip

    synth_clip(tmp_path / "synth", "static-wide", seed=1)
    video = tmp_path / "synth" / "videos" / "static-wide.mp4"
    gt_dir = tmp_path / "synth" / "gt" / "static-wide"

    def run(name: str, **sfm) -> dict:
        configs = {"matches": {"sift_upscale_below": 640}, "sfm": {"num_threads": 1, **sfm}}
        (row,) = _run(tmp_path / name, video, configs)["sfm"]
        return row

    off = {"max_rotation_uncertainty_deg": 1e9, "max_direction_uncertainty_deg": 1e9}
    row = run("off", **off)
    assert row["status"] == "ok", row["reason"]
    m, _ = _eval(tmp_path / "off", row, gt_dir)
    assert m.auc30 < 90  # wrong, and every other check passed it
    assert row["mapper_agreement"] >= 0.9 and row["witness_coverage"] < 0.95

    row = run("rotation")  # the default
    assert row["status"] == "rejected"
    assert row["failed_check"] == "rotation_uncertainty_deg" and row["failed_value"] > 1.0
    assert row["rotation_uncertainty_deg"] == pytest.approx(row["failed_value"])
    assert "loosely held" in row["reason"]  # what the user can do about it

    row = run("direction", max_rotation_uncertainty_deg=1e9)
    assert row["status"] == "rejected"
    assert row["failed_check"] == "direction_uncertainty_deg" and row["failed_value"] > 1.0

    row = run("coverage", **off, min_witness_coverage=0.95)  # off by default
    assert row["status"] == "rejected"
    assert row["failed_check"] == "witness_coverage" and row["failed_value"] < 0.95
