"""The sfm stage: database import + mapping on pycolmap-synthesised data (BA correctness), the checks'
definitions, the reference initialiser and known intrinsics, scene export conventions, and the stage through the
runner on synthetic clips (accuracy, rotation-only rejected, wrong reconstructions rejected)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from stages.common.calib_files import MiddleburyCalib, format_middlebury_calib
from stages.common.geometry import relative_pose, rotation_angle_deg, scale_intrinsics
from stages.common.layout import Scene, read_scene, write_scene
from stages.common.source_match import match_source_keys
from stages.matches.io import MatchesData
from stages.sfm import checks
from stages.sfm.database import build_database, make_camera
from stages.sfm.export import pinhole_ours
from stages.sfm.init import InitialiserError, ReferenceInitialiser, find_reference_scene
from stages.sfm.mapper import CalibrationChangedError, MapperParams, check_calibration_kept, run_mapper
from stages.sfm.stage import MAPPER_CHECKS, _Attempt


def _synthetic(n_frames: int = 8, n_points: int = 400, noise_px: float = 0.0, seed: int = 0):
    """A pycolmap-synthesised reconstruction and the same correspondences as our matches artifact."""
    pycolmap.set_random_seed(seed)
    o = pycolmap.SyntheticDatasetOptions()
    o.num_rigs = 1
    o.num_cameras_per_rig = 1
    o.num_frames_per_rig = n_frames
    o.num_points3D = n_points
    o.camera_width, o.camera_height = 640, 480
    o.camera_params = [500.0, 320.0, 240.0, 0.02]
    o.num_points2D_without_point3D = 0
    gt = pycolmap.synthesize_dataset(o)
    rng = np.random.default_rng(seed)
    ids = sorted(gt.images)
    keypoints, owner = [], []
    for iid in ids:
        im = gt.images[iid]
        xy = np.array([p.xy for p in im.points2D], np.float32)
        keypoints.append(xy + rng.normal(scale=noise_px, size=xy.shape).astype(np.float32))
        owner.append(np.array([p.point3D_id if p.has_point3D() else -1 for p in im.points2D]))
    matches, two_view = {}, []
    for a in range(len(ids)):
        for b in range(a + 1, len(ids)):
            common, ia, ib = np.intersect1d(owner[a], owner[b], return_indices=True)
            keep = common >= 0
            m = np.stack([ia[keep], ib[keep]], 1)
            matches[(a, b)] = m
            # the matches stage's record of the pair: its fundamental matrix (here least squares on all matches)
            f, _ = cv2.findFundamentalMat(keypoints[a][m[:, 0]], keypoints[b][m[:, 1]], cv2.FM_8POINT)
            two_view.append({"i": a, "j": b, "putative": len(m), "inliers": len(m), "h_ratio": 0.1, "F": f.tolist()})
    names = [gt.images[i].name for i in ids]
    data = MatchesData(names, list(range(len(ids))), 640, 480, keypoints, matches, two_view, True)
    return gt, ids, data


def _max_relative_rotation_error(rec, rec_ids, gt, gt_ids) -> float:
    errs = []
    for a in range(len(gt_ids)):
        for b in range(a + 1, len(gt_ids)):
            p = relative_pose(
                checks.cam_from_world(rec.images[rec_ids[a]]), checks.cam_from_world(rec.images[rec_ids[b]])
            )
            g = relative_pose(checks.cam_from_world(gt.images[gt_ids[a]]), checks.cam_from_world(gt.images[gt_ids[b]]))
            errs.append(float(rotation_angle_deg(p[:, :3] @ g[:, :3].T)))
    return max(errs)


@pytest.mark.parametrize("two_view", ["matches", "colmap"])
@pytest.mark.parametrize("kind", ["incremental", "global"])
@pytest.mark.parametrize(("noise", "max_err_deg"), [(0.0, 1e-3), (0.5, 0.2)])
def test_database_import_and_mapping_recover_synthetic_cameras(tmp_path, noise, max_err_deg, kind, two_view):
    """Both mappers, on our own two-view geometries and on COLMAP's verification run again."""
    gt, gt_ids, data = _synthetic(noise_px=noise)
    camera = make_camera(640, 480)
    ids = build_database(tmp_path / "db.db", data, camera, two_view=two_view)
    recs = run_mapper(
        tmp_path / "db.db", tmp_path, MapperParams(kind=kind, num_threads=2), tmp_path / "colmap.log"
    ).models
    rec = recs[0]
    assert rec.num_reg_images() == len(gt_ids)
    assert _max_relative_rotation_error(rec, ids, gt, gt_ids) < max_err_deg
    cam = next(iter(rec.cameras.values()))
    assert cam.focal_length == pytest.approx(500.0, rel=0.01 if noise else 1e-4)
    # the global mapper's k1 lands 0.010 off at 0.5 px noise, with either two-view geometries
    k1_tol = (0.015 if kind == "global" else 0.01) if noise else 1e-4
    assert cam.params[3] == pytest.approx(0.02, abs=k1_tol)
    assert rec.compute_mean_reprojection_error() < (0.9 if noise else 1e-3)
    assert (tmp_path / "colmap.log").stat().st_size > 0


@pytest.mark.parametrize("kind", ["incremental", "global"])
def test_both_mappers_keep_a_given_calibration_as_given(tmp_path, kind):
    """Known intrinsics (a calib.txt) are held fixed by both mappers' bundle adjustments; the global mapper's
    own adjustment would otherwise refine them (KITTI's given focal length comes back 6.8 % off)."""
    _, _, data = _synthetic(noise_px=0.5)
    k = np.array([[505.0, 0.0, 319.5], [0.0, 505.0, 239.5], [0.0, 0.0, 1.0]])  # 1 % long and no k1: held anyway
    camera = make_camera(640, 480, k)
    given = np.array(camera.params)
    ids = build_database(tmp_path / "db.db", data, camera)
    params = MapperParams(kind=kind, refine_intrinsics=False, num_threads=2)
    rec = run_mapper(tmp_path / "db.db", tmp_path, params, tmp_path / "colmap.log").models[0]
    assert rec.num_reg_images() == len(ids)
    np.testing.assert_array_equal(next(iter(rec.cameras.values())).params, given)
    # the stage's guard: a model whose given camera changed is a failed row, never a label
    check_calibration_kept(rec, [camera])
    cam = next(iter(rec.cameras.values()))
    cam.params = given * [1.0, 1.0 + 1e-6, 1.0, 1.0]
    with pytest.raises(CalibrationChangedError, match="camera 1: given intrinsics"):
        check_calibration_kept(rec, [camera])


def test_one_camera_per_frame_is_written_and_each_is_estimated(tmp_path):
    """A photo collection's database: one camera (and rig) per frame, in frame order; the mapper estimates
    each frame's focal length on its own (here all are 500 px, 0.5 px noise)."""
    gt, gt_ids, data = _synthetic(noise_px=0.5)
    cams = [make_camera(640, 480) for _ in data.frames]
    ids = build_database(tmp_path / "db.db", data, cams)
    db = pycolmap.Database.open(str(tmp_path / "db.db"))
    try:
        assert sorted(c.camera_id for c in db.read_all_cameras()) == list(range(1, len(cams) + 1))
        assert [db.read_image(i).camera_id for i in ids] == list(range(1, len(cams) + 1))
        assert len(db.read_all_rigs()) == len(cams)
    finally:
        db.close()
    with pytest.raises(ValueError, match="cameras for"):
        build_database(tmp_path / "db2.db", data, cams[:-1])
    rec = run_mapper(tmp_path / "db.db", tmp_path, MapperParams(num_threads=2), tmp_path / "colmap.log").models[0]
    assert rec.num_reg_images() == len(gt_ids) and rec.num_cameras() == len(cams)
    assert _max_relative_rotation_error(rec, ids, gt, gt_ids) < 0.3
    for cam in checks.registered_cameras(rec):
        assert cam.focal_length == pytest.approx(500.0, rel=0.03)
    assert checks.clip_fov_deg(checks.registered_cameras(rec), 30.0, 120.0) == pytest.approx(
        float(np.median([checks.fov_deg(c) for c in rec.cameras.values()]))
    )


@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_two_frames_get_their_relative_pose_and_every_two_view_track(tmp_path, noise):
    """Two frames, which COLMAP's mappers keep no model of: the essential matrix gives the second camera, and
    triangulation keeps the two-view tracks COLMAP leaves out by default (with two frames, all of them)."""
    from stages.sfm.posed import reconstruct_from_poses
    from stages.sfm.two_view import two_view_initialisation

    gt, gt_ids, data = _synthetic(n_frames=2, n_points=300, noise_px=noise)
    camera = gt.cameras[gt.images[gt_ids[0]].camera_id]
    init = two_view_initialisation(data, [camera])
    g = relative_pose(checks.cam_from_world(gt.images[gt_ids[0]]), checks.cam_from_world(gt.images[gt_ids[1]]))
    # RANSAC's pose, before any refinement: a starting point for bundle adjustment
    assert float(rotation_angle_deg(init.cam_from_worlds[1][:, :3] @ g[:, :3].T)) < 0.05 + 1.0 * noise
    t, t_gt = init.cam_from_worlds[1][:, 3], g[:, 3] / np.linalg.norm(g[:, 3])
    assert np.degrees(np.arccos(np.clip(t @ t_gt, -1, 1))) < 0.2 + 2.0 * noise
    assert np.linalg.norm(t) == pytest.approx(1.0)
    db = tmp_path / "db.db"
    ids = build_database(db, data, camera)
    params = MapperParams(refine_intrinsics=False)
    rec = reconstruct_from_poses(init, [camera], data.frames, ids, db, tmp_path, params, True, tmp_path / "log")
    assert rec.num_reg_images() == 2
    assert rec.num_points3D() >= 0.9 * len(data.matches[(0, 1)])
    assert rec.compute_mean_reprojection_error() < 0.05 + 1.5 * noise
    # two views of 300 points hold the rotation less firmly than the eight views of the test above
    assert _max_relative_rotation_error(rec, ids, gt, gt_ids) < 0.05 + 0.4 * noise


def test_two_frames_without_enough_matches_get_no_pose():
    from stages.sfm.two_view import two_view_initialisation

    gt, gt_ids, data = _synthetic(n_frames=2, n_points=300)
    few = MatchesData(
        *[getattr(data, f) for f in ("frames", "sources", "width", "height", "keypoints")],
        {(0, 1): data.matches[(0, 1)][:10]},
        data.two_view,
        True,
    )
    with pytest.raises(InitialiserError, match="10 verified matches"):
        two_view_initialisation(few, [gt.cameras[gt.images[gt_ids[0]].camera_id]])


def test_clip_fov_is_that_of_the_camera_farthest_out_of_range():
    wide = pycolmap.Camera(model="SIMPLE_PINHOLE", width=640, height=480, params=[100.0, 320, 240])  # 145 deg
    tele = pycolmap.Camera(model="SIMPLE_PINHOLE", width=640, height=480, params=[2000.0, 320, 240])  # 18 deg
    normal = pycolmap.Camera(model="SIMPLE_PINHOLE", width=640, height=480, params=[500.0, 320, 240])  # 65 deg
    assert checks.clip_fov_deg([normal, tele], 30.0, 120.0) == pytest.approx(checks.fov_deg(tele))
    assert checks.clip_fov_deg([wide, normal, tele], 30.0, 120.0) == pytest.approx(checks.fov_deg(wide))
    assert checks.clip_fov_deg([normal], 30.0, 120.0) == pytest.approx(checks.fov_deg(normal))
    assert checks.clip_fov_deg([wide, tele], None, None) == pytest.approx(
        np.median([checks.fov_deg(wide), checks.fov_deg(tele)])
    )


def test_own_two_view_geometries_keep_every_verified_match_and_label_planar_pairs():
    """Our two-view geometries: all of a pair's verified matches and its stored F; a pair whose homography
    explains most matches (h_ratio > 0.8) is PLANAR_OR_PANORAMIC with an H that maps its matches; pairs
    under the inlier minimum are left out."""
    from stages.sfm.database import own_two_view_geometries

    _, _, data = _synthetic(noise_px=0.0)
    planar = (0, 1)
    rng = np.random.default_rng(3)
    h_true = np.array([[1.02, 0.01, 5.0], [-0.01, 0.98, -3.0], [1e-5, 2e-5, 1.0]])
    m = data.matches[planar]
    p1 = rng.uniform([0, 0], [640, 480], size=(len(m), 2)).astype(np.float32)
    q = np.c_[p1, np.ones(len(p1))] @ h_true.T
    data.keypoints[0] = data.keypoints[0].copy()
    data.keypoints[1] = data.keypoints[1].copy()
    data.keypoints[0][m[:, 0]] = p1
    data.keypoints[1][m[:, 1]] = (q[:, :2] / q[:, 2:]).astype(np.float32)
    for t in data.two_view:
        if (t["i"], t["j"]) == planar:
            t["h_ratio"] = 0.97
    small = (2, 3)
    data.matches[small] = data.matches[small][:10]
    geoms = own_two_view_geometries(data, min_inliers=15)
    assert small not in geoms and len(geoms) == len(data.matches) - 1
    cfg = pycolmap.TwoViewGeometryConfiguration
    for pair, g in geoms.items():
        np.testing.assert_array_equal(np.asarray(g.inlier_matches), data.matches[pair])
        assert g.config == (cfg.PLANAR_OR_PANORAMIC if pair == planar else cfg.UNCALIBRATED)
    h = np.asarray(geoms[planar].H)
    h = h / h[2, 2]
    mapped = np.c_[data.keypoints[0][m[:, 0]], np.ones(len(m))] @ h.T
    err = np.linalg.norm(mapped[:, :2] / mapped[:, 2:] - data.keypoints[1][m[:, 1]], axis=1)
    assert np.max(err) < 0.05


def test_focal_sensitivity_is_high_where_the_focal_length_is_observable(tmp_path):
    """pycolmap's synthetic rig views its points from widely different directions: a 25 % wrong focal
    length must cost clearly more reprojection error than the estimate (>= 1.3x the median)."""
    _, gt_ids, data = _synthetic(noise_px=0.5)
    ids = build_database(tmp_path / "db.db", data, make_camera(640, 480))
    rec = run_mapper(tmp_path / "db.db", tmp_path, MapperParams(num_threads=2), tmp_path / "colmap.log").models[0]
    errors = checks.observation_errors(rec)
    assert len(errors) == rec.compute_num_observations()
    assert np.mean(errors) == pytest.approx(rec.compute_mean_reprojection_error(), rel=1e-6)
    before = next(iter(rec.cameras.values())).params.copy()
    full = checks.focal_sensitivity(rec, max_points=10**9)
    assert full > 1.3
    np.testing.assert_array_equal(next(iter(rec.cameras.values())).params, before)  # rec itself untouched
    assert len(ids) == len(gt_ids)
    # on a spread third of the points (133 of 400) the statistic is the same within a few per cent, rec
    # untouched
    n = rec.num_points3D()
    sub = checks.subsampled(rec, n // 3)
    assert sub.num_points3D() == n // 3 and rec.num_points3D() == n
    assert sub.num_reg_images() == rec.num_reg_images()
    assert checks.focal_sensitivity(rec, max_points=n // 3) == pytest.approx(full, rel=0.08)
    assert checks.subsampled(rec, n) is rec


def _bent(rec: pycolmap.Reconstruction) -> pycolmap.Reconstruction:
    """A copy of ``rec`` whose path bends: the second half of its frames turn 10 degrees about their own centres."""
    bent = pycolmap.Reconstruction(rec)
    turn = pycolmap.Rotation3d(np.array([0.0, np.sin(np.radians(5)), 0.0, np.cos(np.radians(5))]))
    for iid in sorted(bent.images)[len(bent.images) // 2 :]:
        frame = bent.frames[bent.images[iid].frame_id]
        pose = frame.rig_from_world
        frame.rig_from_world = pycolmap.Rigid3d(turn * pose.rotation, turn * pose.translation)
    return bent


def test_mapper_agreement_is_one_for_the_same_poses_and_drops_with_a_bent_path():
    gt, _, _ = _synthetic(n_frames=8)
    assert checks.mapper_agreement(gt, pycolmap.Reconstruction(gt)) == 1.0
    # a similarity transform of the whole model changes no relative pose
    moved = pycolmap.Reconstruction(gt)
    moved.transform(
        pycolmap.Sim3d(
            2.5,
            pycolmap.Rotation3d(np.array([0.1, 0.2, 0.3, 1.0]) / np.linalg.norm([0.1, 0.2, 0.3, 1.0])),
            [1.0, -2.0, 0.5],
        )
    )
    assert checks.mapper_agreement(gt, moved) == pytest.approx(1.0)
    bent = _bent(gt)
    # the 4 x 4 pairs across the bend disagree in rotation by 10 degrees; within the turned half each
    # baseline, seen from the turned cameras, points 10 degrees off: only the 6 pairs of the first half agree
    assert checks.mapper_agreement(gt, bent) == pytest.approx(6 / 28)
    assert checks.mapper_agreement(gt, bent, max_err_deg=25.0) == 1.0  # every error is below 2 x 10 degrees
    assert checks.mapper_agreement(gt, None) == 0.0


def test_pair_consistency_trusts_a_witness_only_where_its_matches_prefer_it():
    """Witnesses of 30 matches (0.5 px noise) from the centre of a 640 x 480 view are ill-conditioned: their
    re-estimated poses miss the true ones by more than 5 degrees (rotation) or 10 (translation direction) on
    many pairs. The true model explains their matches as well as they do, so it is consistent; a model bent
    by 10 degrees does not explain them."""
    gt, ids, data = _synthetic(n_frames=8, n_points=800, noise_px=0.5)
    central = {}
    for pair, m in data.matches.items():
        d = np.linalg.norm(data.keypoints[pair[0]][m[:, 0]] - np.array([320.0, 240.0]), axis=1)
        central[pair] = m[np.argsort(d)[:30]]
    witnesses = checks.pair_witnesses(gt, ids, data.keypoints, central, min_matches=30)
    assert len(witnesses) >= 20
    assert np.mean([w.rot_err > 5 or w.dir_err > 10 for w in witnesses]) > 0.2  # the premise: angles mislead
    assert checks.pair_consistency(witnesses) == 1.0
    assert min(w.explained_share for w in witnesses) > 0.9
    assert checks.pair_consistency(checks.pair_witnesses(_bent(gt), ids, data.keypoints, central, min_matches=30)) < 0.4
    # with all matches the witnesses are well-conditioned, and the verdicts are the same
    full = checks.pair_witnesses(gt, ids, data.keypoints, data.matches)
    assert len(full) == 28 and max(max(w.rot_err, w.dir_err) for w in full) < 2.0
    assert checks.pair_consistency(full) == 1.0
    assert checks.pair_consistency(checks.pair_witnesses(_bent(gt), ids, data.keypoints, data.matches)) < 0.4
    assert checks.pair_consistency([]) == 1.0


def test_sampson_inliers_count_points_near_the_epipolar_geometry():
    rng = np.random.default_rng(0)
    pts = rng.uniform([-1, -1, 4], [1, 1, 8], size=(200, 3))
    angle = np.radians(10)
    rot = np.array([[np.cos(angle), 0, np.sin(angle)], [0, 1, 0], [-np.sin(angle), 0, np.cos(angle)]])
    rel = np.c_[rot, [-1.0, 0.1, 0.2]]
    x1 = pts[:, :2] / pts[:, 2:]
    cam2 = pts @ rot.T + rel[:, 3]
    x2 = cam2[:, :2] / cam2[:, 2:]
    e = checks.essential_from_pose(rel)
    assert checks.sampson_inliers(e, x1, x2, 1e-6) == 200
    x2[:50] += 0.01  # 50 points moved by 1 % of the focal length, far beyond the 0.1 % threshold
    assert checks.sampson_inliers(e, x1, x2, 1e-3) == 150
    assert checks.sampson_inliers(np.zeros((3, 3)), x1, x2, 1e-3) == 0  # zero baseline: no epipolar geometry


def test_a_witness_model_may_be_incomplete_but_not_wrong():
    """The other mapper's model cross-checks only when it fails no check that describes a wrong model; a
    model that registers too few frames still counts for the frames it has, from half of the clip on."""
    gt, _, _ = _synthetic(n_frames=8)
    th = checks.Thresholds()
    good = {"registered_ratio": 1.0, "pair_consistency": 1.0, "mean_reprojection_error": 0.5}
    assert _Attempt("incremental", "essential", gt, 1, good, None).is_witness(th, 8)
    partial = {**good, "registered_ratio": 0.5}
    att = _Attempt("incremental", "essential", gt, 1, partial, checks.first_failure(partial, th))
    assert att.failure is not None and att.failure[0] == "registered_ratio"
    assert att.is_witness(th, 16)  # 8 of 16 frames
    assert not att.is_witness(th, 17)
    bent = {**good, "pair_consistency": 0.6}
    assert not _Attempt("global", "essential", gt, 1, bent, checks.first_failure(bent, th)).is_witness(th, 8)
    assert not _Attempt("global", "essential", None, 0, {}, ("registered_ratio", 0.0)).is_witness(th, 8)


def test_witness_coverage_is_the_share_of_frames_both_models_registered():
    gt, _, _ = _synthetic(n_frames=8)
    assert checks.witness_coverage(gt, gt) == 1.0
    partial = pycolmap.Reconstruction(gt)
    for image_id in sorted(partial.reg_image_ids())[-2:]:
        partial.deregister_frame(partial.images[image_id].frame_id)
    assert checks.witness_coverage(gt, partial) == pytest.approx(6 / 8)
    assert checks.witness_coverage(partial, gt) == 1.0  # every frame of the partial model is in the other


def test_fov_and_distortion_ratio_match_their_definitions():
    cam = pycolmap.Camera(model="PINHOLE", width=1000, height=500, params=[500, 500, 500, 250])
    assert checks.fov_deg(cam) == pytest.approx(90.0, abs=1e-9)
    assert checks.distortion_ratio(cam) == pytest.approx(0.0, abs=1e-9)
    k, f = 0.05, 400.0
    cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=640, height=480, params=[f, 320, 240, k])
    rho_d = np.hypot(320, 240) / f  # the corner, normalised; rho_d = rho_u (1 + k rho_u^2)
    roots = np.roots([k, 0, 1, -rho_d])
    rho_u = float(min(r.real for r in roots if abs(r.imag) < 1e-9 and r.real > 0))
    assert checks.distortion_ratio(cam) == pytest.approx(abs(rho_d - rho_u) / rho_d, rel=1e-4)


def test_first_failure_names_the_check_and_value():
    th = checks.Thresholds()
    good = {
        "registered_ratio": 1.0,
        "fov_deg": 60.0,
        "distortion_ratio": 0.01,
        "median_parallax_deg": 5.0,
        "mean_reprojection_error": 0.5,
        "pair_consistency": 0.95,
    }
    assert checks.first_failure(good, th) is None
    assert checks.first_failure({**good, "registered_ratio": 0.99}, th) == ("registered_ratio", 0.99)
    assert checks.first_failure({**good, "fov_deg": 125.0}, th) == ("fov_deg", 125.0)
    assert checks.first_failure({**good, "distortion_ratio": 0.2}, th) == ("distortion_ratio", 0.2)
    assert checks.first_failure({**good, "median_parallax_deg": 0.3}, th) == ("median_parallax_deg", 0.3)
    assert checks.first_failure({**good, "focal_sensitivity": 1.01}, th) == ("focal_sensitivity", 1.01)
    assert checks.first_failure({**good, "focal_sensitivity": 1.5}, th) is None


def test_source_keys_match_by_stem_value_or_position():
    assert match_source_keys(["0001.jpg", "0003.png", "x.png"], ["0001.png", "0002.png", "0003.png"]).tolist() == [
        0,
        2,
        -1,
    ]
    assert match_source_keys([4, 9], [0, 4, 8]).tolist() == [1, -1]
    assert match_source_keys([1, 2], ["a.png", "b.png", "c.png"]).tolist() == [1, 2]


def _ref_scene(root: Path, name: str) -> Scene:
    rng = np.random.default_rng(0)
    n = 4
    poses = np.tile(np.eye(4)[:3], (n, 1, 1))
    poses[:, :, 3] = rng.normal(size=(n, 3))
    k = np.array([[800.0, 0, 399.5], [0, 800, 299.5], [0, 0, 1]])
    scene = Scene(
        [f"{i:04d}.png" for i in range(n)], poses, np.tile(k, (n, 1, 1)), sources=[f"{i:04d}.jpg" for i in range(n)]
    )
    write_scene(root / name, scene)
    return scene


def test_reference_initialiser_matches_frames_and_scales_intrinsics(tmp_path):
    ref = _ref_scene(tmp_path, "fountain")
    frames = [
        {
            "name": f"{q:05d}.png",
            "source": f"{s:04d}.png",
            "width": 400,
            "height": 300,
            "scale": 0.5,
            "source_width": 800,
            "source_height": 600,
        }
        for q, s in enumerate([2, 0, 7])
    ]
    init = ReferenceInitialiser(tmp_path).initialise(
        str(tmp_path / "sources" / "fountain" / "images"), frames, tmp_path
    )
    assert init.known.tolist() == [True, True, False]
    assert np.allclose(init.cam_from_worlds[0], ref.cam_from_worlds[2])
    assert np.allclose(init.intrinsics[1], scale_intrinsics(ref.intrinsics[0], 0.5))
    assert init.intrinsics[1][0, 2] == pytest.approx((399.5 + 0.5) * 0.5 - 0.5)
    assert find_reference_scene(tmp_path / "fountain", "anything") == tmp_path / "fountain"
    with pytest.raises(InitialiserError, match="no reference scene"):
        ReferenceInitialiser(tmp_path).initialise(str(tmp_path / "sources" / "other" / "clip.mp4"), frames, tmp_path)


def test_export_intrinsics_use_integer_pixel_centres():
    cam = pycolmap.Camera(model="SIMPLE_RADIAL", width=640, height=480, params=[500, 320, 240, 0.0])
    k = pinhole_ours(cam)
    assert k[0, 2] == 319.5 and k[1, 2] == 239.5 and k[0, 0] == 500
    known = np.array([[600.0, 0, 300.0], [0, 610, 200], [0, 0, 1]])
    c = make_camera(640, 480, known)
    assert c.model.name == "PINHOLE" and np.allclose(c.params, [600, 610, 300.5, 200.5])


# ---- the stage through the runner ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from annotate.synth.writer import synth_clip

    root = tmp_path_factory.mktemp("synth")
    for name, n in (("static-wide", None), ("rotation-only", 12), ("static-orbit", 16)):
        synth_clip(root, name, seed=0, n_frames=n)
    return root


def _run(workdir: Path, source: Path, configs: dict | None = None):
    from test_matches import run_stages

    _, rows = run_stages(workdir, [source], "ingest,matches,sfm", configs)
    return rows


def _eval(workdir: Path, row: dict, gt_dir: Path):
    from annotate.evaluation import evaluate_scene

    art = workdir / row["artifact_dir"]
    frames = json.loads(next((workdir / "clips").glob("*/ingest-*/frames.json")).read_text())
    pred = read_scene(art / "scene", load_images=False)
    gt = read_scene(gt_dir, load_images=False, load_depths=False)
    return evaluate_scene(pred, gt, universe=[f["source"] for f in frames]), pred


def test_stage_reconstructs_an_orbit_accurately(synth, tmp_path):
    w = tmp_path / "w"
    rows = _run(w, synth / "videos" / "static-orbit.mp4")
    (row,) = rows["sfm"]
    assert row["status"] == "ok", (row["reason"], row["error"])
    assert row["registered_ratio"] == 1.0 and row["init"] == "essential"
    assert 30 < row["fov_deg"] < 120 and row["distortion_ratio"] < 0.1 and row["pair_consistency"] >= 0.8
    m, pred = _eval(w, row, synth / "gt" / "static-orbit")
    assert m.auc3 >= 80 and m.auc30 >= 95
    assert pred.image_names == [f"{k:05d}.png" for k in range(16)] and pred.sources == list(range(16))
    gt_k = read_scene(synth / "gt" / "static-orbit", load_images=False, load_depths=False).intrinsics[0]
    assert pred.intrinsics[0][0, 0] == pytest.approx(gt_k[0, 0], rel=0.03)
    assert pred.intrinsics[0][0, 2] == pytest.approx(gt_k[0, 2], abs=1e-6)  # principal point fixed at the centre
    assert (w / row["artifact_dir"] / "sparse" / "images.bin").is_file()
    assert (w / row["artifact_dir"] / "colmap.log").stat().st_size > 0


def test_one_thread_gives_the_same_model_byte_for_byte(synth, tmp_path):
    """With sfm.num_threads = 1, two runs from scratch (ingest, matches, sfm) write identical COLMAP models;
    with COLMAP's 2 threads they differ from run to run (docs/benchmarks.md, "Reproducibility")."""
    models = []
    for name in ("a", "b"):
        w = tmp_path / name
        rows = _run(w, synth / "videos" / "static-orbit.mp4", {"sfm": {"num_threads": 1}})
        (row,) = rows["sfm"]
        assert row["status"] == "ok", row["reason"]
        sparse = w / row["artifact_dir"] / "sparse"
        models.append({f.name: f.read_bytes() for f in sorted(sparse.iterdir())})
    assert set(models[0]) >= {"cameras.bin", "images.bin", "points3D.bin"}
    assert models[0] == models[1]


def test_wide_baseline_clip_is_never_accepted_with_wrong_poses(synth, tmp_path):
    """static-wide (8 views over 160 deg at 320 x 240) gives few matches between frames more than two
    apart, and both pycolmap mappers produce wrong models from them. Whatever comes out, the stage may
    accept it only if its poses are right."""
    w = tmp_path / "w"
    rows = _run(w, synth / "videos" / "static-wide.mp4")
    (row,) = rows["sfm"]
    assert row["status"] in ("ok", "rejected"), row["error"]
    if row["status"] == "ok":
        m, _ = _eval(w, row, synth / "gt" / "static-wide")
        assert m.auc30 >= 90
    else:
        # which check fires depends on which mapper's model ranks first, and the 2-thread mappers are not
        # bit-reproducible: seen are registered_ratio, pair_consistency and (global model) distortion_ratio
        assert row["failed_check"] in MAPPER_CHECKS, row["reason"]


def test_a_model_its_own_witnesses_doubt_is_accepted_only_when_the_other_mapper_confirms_it(synth, tmp_path):
    """static-wide with 2x-upsampled SIFT: one mapper's model can fail pair consistency while the other's
    passes it at most of its witnesses with its translations far off. A model below the cross-check's pair
    consistency needs the other mapper's model to agree, and a wrong model agrees with nothing."""
    w = tmp_path / "w"
    rows = _run(w, synth / "videos" / "static-wide.mp4", {"matches": {"sift_upscale_below": 400}})
    (row,) = rows["sfm"]
    assert row["status"] in ("ok", "rejected"), row["error"]
    if row["status"] == "ok":
        m, _ = _eval(w, row, synth / "gt" / "static-wide")
        assert m.auc3 >= 60 and m.auc30 >= 90, (m.auc3, m.auc30)
    else:
        # a wrong incremental model can pass pair consistency and be stopped by its undetermined focal
        # length before the cross-check
        assert row["failed_check"] in (*MAPPER_CHECKS, "focal_sensitivity"), row["reason"]


def test_rotation_only_clip_is_rejected_by_a_check(synth, tmp_path):
    rows = _run(tmp_path / "w", synth / "videos" / "rotation-only.mp4")
    (row,) = rows["sfm"]
    assert row["status"] == "rejected"
    assert row["failed_check"] == "homography_ratio" and row["failed_value"] > 0.95
    assert row["reason"].startswith("check homography_ratio failed")


def test_reference_intrinsics_and_poses_without_refinement_reproduce_the_reference(synth, tmp_path):
    w = tmp_path / "w"
    cfg = {
        "sfm": {
            "initialiser": "reference",
            "reference_root": str(synth / "gt"),
            "init": "always",
            "intrinsics": "reference",
            "refine": False,
        }
    }
    rows = _run(w, synth / "videos" / "static-orbit.mp4", cfg)
    (row,) = rows["sfm"]
    assert row["status"] == "ok", (row["reason"], row["error"])
    assert row["init"] == "feed-forward:reference" and row["intrinsics_source"] == "reference"
    m, pred = _eval(w, row, synth / "gt" / "static-orbit")
    assert m.auc3 == pytest.approx(100.0) and m.registered_fraction == 1.0
    gt_k = read_scene(synth / "gt" / "static-orbit", load_images=False, load_depths=False).intrinsics[0]
    assert np.allclose(pred.intrinsics[0], gt_k, atol=1e-6)
    assert row["mean_reprojection_error"] < 1.0
    # poses kept as given are not the data's: their uncertainty under the data is not measured
    assert row["rotation_uncertainty_deg"] is None and row["direction_uncertainty_deg"] is None


def _middlebury_pair(gt_dir: Path, folder: Path, a: int, b: int, shift: int) -> Scene:
    """Frames a and b of a rendered clip as a Middlebury-format stereo folder: im0 is frame a without its
    last ``shift`` columns, im1 frame b without its first ``shift`` (so cam1's cx is ``shift`` px less),
    and calib.txt with both cameras. Returns the GT scene."""
    gt = read_scene(gt_dir)
    folder.mkdir()
    h, w = gt.images[a].shape[:2]
    cv2.imwrite(str(folder / "im0.png"), cv2.cvtColor(gt.images[a][:, : w - shift], cv2.COLOR_RGB2BGR))
    cv2.imwrite(str(folder / "im1.png"), cv2.cvtColor(gt.images[b][:, shift:], cv2.COLOR_RGB2BGR))
    k0, k1 = gt.intrinsics[a].copy(), gt.intrinsics[b].copy()
    k1[0, 2] -= shift
    calib = MiddleburyCalib(k0, k1, -float(shift), 100.0, (w - shift, h))
    (folder / "calib.txt").write_text(format_middlebury_calib(calib) + "ndisp=64\n")
    return gt


@pytest.mark.parametrize("cameras", ["auto", "shared"])
def test_middlebury_calibration_gives_each_frame_its_own_camera(synth, tmp_path, cameras):
    """A stereo pair in Middlebury's layout (im0, im1, calib.txt whose cam0 and cam1 differ in cx): ingest
    reads a K per image and sfm gives each frame its own, held fixed. The control, one shared camera (the
    first frame's K), fits the same matches with the right frame's pose off instead."""
    gt = _middlebury_pair(synth / "gt" / "static-orbit", tmp_path / "pair", 5, 6, 12)
    rows = _run(tmp_path / "w", tmp_path / "pair", {"sfm": {"cameras": cameras}})
    (ingest,) = rows["ingest"]
    assert ingest["calibration"] == str(tmp_path / "pair" / "calib.txt")
    (row,) = rows["sfm"]
    assert row["status"] == "ok", row["reason"]
    assert row["mapper"] == "two-view" and row["intrinsics_source"] == "input"
    assert row["n_cameras"] == (2 if cameras == "auto" else 1)
    pred = read_scene(tmp_path / "w" / row["artifact_dir"] / "scene", load_images=False, load_depths=False)
    rel = relative_pose(pred.cam_from_worlds[0], pred.cam_from_worlds[1])
    ref = relative_pose(gt.cam_from_worlds[5], gt.cam_from_worlds[6])
    rot = float(rotation_angle_deg(rel[:, :3] @ ref[:, :3].T))
    cos = rel[:, 3] @ ref[:, 3] / np.linalg.norm(rel[:, 3]) / np.linalg.norm(ref[:, 3])
    trans = float(np.degrees(np.arccos(np.clip(cos, -1, 1))))
    # own cameras: rotation and translation direction within a tenth of a degree; one shared camera is off
    if cameras == "auto":
        assert pred.intrinsics[1][0, 2] == pytest.approx(pred.intrinsics[0][0, 2] - 12, abs=1e-6)
        assert rot < 0.1 and trans < 0.2
    else:
        assert trans > 0.3
