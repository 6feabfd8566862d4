"""The sfm stage's initialiser path: cameras from an initialiser seed COLMAP where essential-matrix RANSAC
finds too few inliers, the mappers register too few frames or the focal length is unobservable.

A stand-in initialiser (the reference backend with ``sfm.reference_noise``) returns GT cameras with a good
network's errors, or a bad one's; the ``vggt`` backend runs a small random-weight VGGT through the same path.
Each clip's ingest and matches run once per module; every sfm variant reuses them.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

GOOD = (3.0, 1.0, 2.0)  #: focal %, rotation deg, translation-direction deg: what a good network gives
BAD = (30.0, 10.0, 0.0)  #: a wrong network
MIN_AUC3, MIN_AUC30 = 80.0, 95.0  #: a good initialiser's clips, as accepted
MAX_FOCAL_PCT = 3.0 + 1e-3  #: the stand-in's 3 % focal error, held, plus ingest's rounding of the frame scale
VGGT_FIXTURE = Path("../shared/reference/parity/vggt")


def run_sfm(workdir: Path, source: Path, sfm: dict, ingest: dict | None = None) -> dict:
    """ingest -> matches -> sfm on one clip (upstream artifacts reused across calls); the sfm row."""
    from test_matches import run_stages

    configs = {"sfm": sfm, "ingest": ingest or {}}
    from annotate.pipeline import RunConfig, configured_pipeline
    from annotate.runner.driver import resolve_dependencies

    _, rows = run_stages(workdir, [source], "ingest,matches,sfm", configs)
    pipeline = configured_pipeline(RunConfig(stages=configs))
    _, hashes = resolve_dependencies(
        {k: pipeline[k] for k in ("ingest", "matches", "sfm")}, ["ingest", "matches", "sfm"]
    )
    (row,) = [r for r in rows["sfm"] if r["config_hash"] == hashes["sfm"]]  # this configuration's row
    return row


def score(workdir: Path, row: dict, gt):
    from annotate.evaluation import evaluate_scene
    from stages.common.layout import read_scene

    frames = json.loads(next((workdir / "clips").glob("*/ingest-*/frames.json")).read_text())
    pred = read_scene(workdir / row["artifact_dir"] / "scene", load_images=False)
    return evaluate_scene(pred, gt, universe=[f["source"] for f in frames])


def stand_in(root: Path, noise: tuple[float, float, float]) -> dict:
    return {"initialiser": "reference", "reference_root": str(root), "reference_noise": list(noise)}


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from annotate.synth.writer import synth_clip

    root = tmp_path_factory.mktemp("synth")
    synth_clip(root, "static-forward", seed=0)
    for seed in (0, 2):
        synth_clip(root / f"wide-{seed}", "static-wide", seed=seed)
    return root


def _gt(root: Path, name: str):
    from stages.common.layout import read_scene

    return read_scene(root / "gt" / name, load_images=False, load_depths=False)


@pytest.mark.slow
def test_forward_motion_is_accepted_with_a_good_initialisers_focal_and_rejected_with_a_bad_one(synth, tmp_path):
    w, video = tmp_path / "w", synth / "videos" / "static-forward.mp4"
    gt = _gt(synth, "static-forward")
    row = run_sfm(w, video, stand_in(synth / "gt", GOOD))
    assert row["status"] == "ok", row["reason"]
    assert row["init"] == "feed-forward:reference+noise" and row["init_reason"] in ("focal_unobservable", "few_inliers")
    assert row["focal_source"] == "initialiser"
    assert row["focal_prior_px"] == pytest.approx(row["focal_px"], rel=1e-9)  # held
    m = score(w, row, gt)
    assert m.auc3 >= MIN_AUC3 and m.auc30 >= MIN_AUC30 and m.focal_error_pct <= MAX_FOCAL_PCT
    assert row["initialiser_rotation_deg"] < 3.0

    # an initialiser with no cameras for the clip leaves it its own verdict
    (tmp_path / "empty").mkdir()
    none = run_sfm(w, video, stand_in(tmp_path / "empty", GOOD))
    assert none["status"] == "rejected" and none["failed_check"] and none["init_reason"] is None, none["error"]

    bad = run_sfm(w, video, stand_in(synth / "gt", BAD))
    assert bad["init_reason"] is not None
    if bad["status"] == "ok":
        assert score(w, bad, gt).auc30 >= MIN_AUC30
    else:
        assert bad["status"] == "rejected" and bad["failed_check"], bad["reason"]

    # the clip's current row is the bad stand-in's: status says why the initialiser ran and how it ended
    from manifests.inspect import initialiser_use

    assert initialiser_use(w) == {bad["init_reason"]: {bad["status"]: 1}}
    assert bad["status"] == "ok" or bad["reason_code"] == f"sfm.{bad['failed_check']}"


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 2])
def test_wide_baseline_is_accepted_accurately_or_rejected_by_a_named_check(synth, tmp_path, seed):
    root = synth / f"wide-{seed}"
    w, video, gt = tmp_path / "w", root / "videos" / "static-wide.mp4", _gt(root, "static-wide")
    for noise in (GOOD, BAD):
        row = run_sfm(w, video, stand_in(root / "gt", noise))
        if row["status"] == "ok":
            assert score(w, row, gt).auc30 >= MIN_AUC30, (noise, row["init_reason"])
        else:
            assert row["status"] == "rejected" and row["failed_check"], (noise, row["reason"], row["error"])


@pytest.mark.slow
def test_kitti_without_its_calibration_is_accepted_with_a_good_initialiser(shared_data, tmp_path):
    from annotate.gt import ReaderOptions, read_gt
    from stages.common.layout import write_scene

    gt = read_gt(shared_data / "kitti_odometry_seq_a", options=ReaderOptions(load_images=False))
    write_scene(tmp_path / "ref" / "image_l", gt)
    w, source = tmp_path / "w", shared_data / "kitti_odometry_seq_a" / "image_l"
    row = run_sfm(w, source, {**stand_in(tmp_path / "ref", GOOD), "intrinsics": "estimate"})
    assert row["status"] == "ok", row["reason"]
    assert row["init_reason"] == "focal_unobservable" and row["focal_source"] == "initialiser"
    m = score(w, row, gt)
    assert m.auc3 >= MIN_AUC3 and m.auc30 >= MIN_AUC30 and m.focal_error_pct <= MAX_FOCAL_PCT
    bad = run_sfm(w, source, {**stand_in(tmp_path / "ref", BAD), "intrinsics": "estimate"})
    assert bad["status"] == "rejected" or score(w, bad, gt).auc30 >= MIN_AUC30, bad["reason"]


def test_noise_has_the_stated_size():
    from stages.sfm.init import Initialisation, InitNoise, perturb

    n = 12
    poses = np.tile(np.eye(4)[:3], (n, 1, 1))
    poses[:, 2, 3] = -np.arange(n)  # a camera walking forward along z, 1 unit per frame
    ks = np.tile(np.array([[500.0, 0, 320], [0, 500, 240], [0, 0, 1]]), (n, 1, 1))
    init = perturb(Initialisation(poses, ks, np.ones(n, bool), "ref"), InitNoise(3.0, 1.0, 2.0, seed=4))
    assert abs(init.intrinsics[0, 0, 0] / 500 - 1) == pytest.approx(0.03)
    angles = [np.degrees(np.arccos(np.clip((np.trace(p[:, :3]) - 1) / 2, -1, 1))) for p in init.cam_from_worlds]
    np.testing.assert_allclose(angles, 1.0, atol=1e-6)
    centres = np.stack([-p[:, :3].T @ p[:, 3] for p in init.cam_from_worlds])
    steps = np.diff(centres, axis=0)
    turn = np.degrees(np.arccos(steps[:, 2] / np.linalg.norm(steps, axis=1)))
    assert 0.5 < np.median(turn) < 6.0


def test_initialiser_frames_are_spread_over_the_clip():
    from stages.sfm.feed_forward import spread

    assert spread(5, 24) == [0, 1, 2, 3, 4]
    assert spread(50, 6) == [0, 10, 20, 29, 39, 49]
    with pytest.raises(ValueError):
        spread(10, 1)


def test_weights_kind_is_read_from_the_keys(tmp_path):
    import torch
    from safetensors.torch import save_file

    from annotate.trainer.camera_predictor import load_camera_predictor, weights_kind
    from annotate.trainer.model.checkpoint import CheckpointError
    from annotate.trainer.model.vggt_omega import VGGTOmega, preset

    omega = VGGTOmega(preset("tiny"))
    save_file(omega.state_dict(), str(tmp_path / "model.safetensors"))
    predictor = load_camera_predictor(tmp_path / "model.safetensors")
    assert predictor.kind == "vggt-omega"
    frames = [np.random.default_rng(i).integers(0, 255, (120, 160, 3), dtype=np.uint8) for i in range(3)]
    cams = predictor.predict(frames)
    assert cams.cam_from_worlds.shape == (3, 3, 4) and cams.intrinsics.shape == (3, 3, 3)
    assert np.allclose(cams.intrinsics[:, 0, 2], 160 / 2 - 0.5) and np.allclose(cams.intrinsics[:, 1, 2], 60 - 0.5)

    images = torch.rand(1, 2, 3, 112, 224)  # multiples of both patch sizes, 14 and 16
    with torch.no_grad():  # the cameras-only path gives forward's cameras
        torch.testing.assert_close(omega.cameras(images), omega(images)["pose_enc"], rtol=0, atol=0)
    vggt = load_camera_predictor(VGGT_FIXTURE / "state_dict.safetensors")
    assert vggt.kind == "vggt"
    with torch.no_grad():
        torch.testing.assert_close(vggt.model.cameras(images), vggt.model(images)["pose_enc"], rtol=0, atol=0)
    assert weights_kind(["camera_head.empty_pose_tokens", "aggregator.camera_token"]) == "vggt"
    torch.save({"encoder.weight": torch.zeros(2)}, tmp_path / "other.pt")
    with pytest.raises(CheckpointError):
        load_camera_predictor(tmp_path / "other.pt")


@pytest.mark.slow
def test_vggt_backend_seeds_the_model_and_a_random_network_never_passes_wrong_poses(synth, tmp_path):
    """VGGT's architecture at the parity fixture's size with its random weights, loaded from a file as a
    user's weights are: 8 of the 24 frames go through it, the others are registered against the model it
    seeds, and the result is accepted only if accurate."""
    import shutil

    weights = tmp_path / "weights"
    weights.mkdir()
    shutil.copy(VGGT_FIXTURE / "state_dict.safetensors", weights / "model.safetensors")
    shutil.copy(VGGT_FIXTURE / "config.json", weights / "config.json")
    w, video = tmp_path / "w", synth / "videos" / "static-forward.mp4"
    sfm = {"initialiser": "vggt", "initialiser_weights": str(weights / "model.safetensors"), "init": "always"}
    row = run_sfm(w, video, {**sfm, "initialiser_max_frames": 8})
    assert row["init"] == "feed-forward:vggt:vggt" and row["init_reason"] == "always"
    assert row["mapper"] == "initialiser" and row["focal_prior_px"] > 0
    if row["status"] == "ok":
        m = score(w, row, _gt(synth, "static-forward"))
        assert m.auc30 >= MIN_AUC30
    else:
        assert row["status"] == "rejected" and row["failed_check"], (row["reason"], row["error"])
