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


def _noisy_adjusted(gt: pycolmap.Reconstruction, noise_px: float, rng: np.random.Generator) -> pycolmap.Reconstruction:
    rec = pycolmap.Reconstruction(gt)
    for im in rec.images.values():
        for p in im.points2D:
            if p.has_point3D():
                p.xy = np.asarray(p.xy) + rng.normal(scale=noise_px, size=2)
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_principal_point = False
    opts.print_summary = False
    pycolmap.bundle_adjustment(rec, opts)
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
        assert 0.05 < measured < 2.0  # a regime where the test means something
        assert float(np.mean(predicted[key])) == pytest.approx(measured, rel=0.2), key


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
    value, _ = checks.pose_uncertainty_deg(rec, True)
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
    assert max(checks.pose_uncertainty_deg(base, True)) < 0.3
    rec = pycolmap.Reconstruction(base)
    _split(rec)
    with pytest.raises(CovarianceError):
        pose_uncertainty(rec)
    rotation, direction = checks.pose_uncertainty_deg(rec, True)
    assert rotation == direction == float("inf")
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
    assert checks.pose_uncertainty_deg(rec, True) == (float("inf"), float("inf"))
    assert checks.first_failure({"rotation_uncertainty_deg": float("inf")}, checks.Thresholds())[0] == (
        "rotation_uncertainty_deg"
    )


def test_sparse_model_with_one_frame_flipped_is_rejected_by_each_new_check(tmp_path: Path):
    """static-wide, seed 1, SIFT on 2x-upsampled frames: the global mapper places frame 7 (12 points) 160 deg
    off, and its model passes registration, reprojection, pair consistency (0.92) and mapper agreement
    (1.0: the incremental witness did not register frame 7); sfm version 11 accepted it at AUC@3 75.0. With
    the new checks off the stage still accepts it (the provocation holds); each of them alone rejects it:
    its rotation uncertainty (about 2.1 degrees for frame 7, at most 0.6 for every correct static-wide
    model), its direction uncertainty (1.6 degrees, at most 0.4), or the witness's coverage (6 of 8 frames;
    off by default)."""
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
