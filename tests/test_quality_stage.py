"""The quality stage's ``process`` on hand-built upstream artifacts: features from sfm's scene/ and
sparse/ (a real COLMAP binary model) and consistency's depths/masks, rule checks, model verdicts."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest

from annotate.synth.clip import render_preset
from classifiers.corpus import BaseClip, build_corpus
from classifiers.ensemble import EnsembleConfig, NotTrainedError
from classifiers.io import save_model
from classifiers.perturb import Perturbation, apply_perturbation
from classifiers.training import train_model
from stages.base import ClipInput, StageContext, Status
from stages.common.geometry import project, unproject_depth
from stages.common.layout import Scene, write_scene
from stages.quality.schema import QUALITY, QUALITY_FEATURES
from stages.quality.stage import Config, QualityStage

REASON_CODES_RULES = ("quality.registered_ratio", "quality.fov", "quality.distortion_ratio")

CLIP = ClipInput(clip_id="c0", source="videos/orbit.mp4")
RULES_ONLY = Config(model_dir=None)
SFM_ROW = {
    "registered_ratio": 1.0,
    "fov_deg": 65.0,
    "distortion_ratio": 0.01,
    "mean_reprojection_error": 0.6,
    "mean_track_length": 5.5,
}


@pytest.fixture(scope="module")
def gt():
    return render_preset("static-orbit", seed=0, n_frames=12, size=(64, 48)).to_scene()


def write_sparse(target: Path, scene: Scene, n_points: int = 150) -> None:
    """A COLMAP binary model of ``scene``: pinhole cameras, its poses, points sampled from frame 0's
    depth with a track in every frame they project into."""
    import pycolmap

    h, w = scene.depths.shape[1:]
    k = scene.intrinsics[0]
    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(
        pycolmap.Camera.create_from_model_id(1, pycolmap.CameraModelId.SIMPLE_PINHOLE, k[0, 0], w, h)
    )
    pts = unproject_depth(k, scene.cam_from_worlds[0], scene.depths[0]).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)][:: max(1, len(pts) // n_points)][:n_points]
    obs: dict[int, list[tuple[int, int]]] = {i: [] for i in range(len(pts))}
    for i, (name, pose) in enumerate(zip(scene.image_names, scene.cam_from_worlds, strict=True)):
        uv, z = project(scene.intrinsics[i], pose, pts)
        ok = np.flatnonzero((z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < w) & (uv[:, 1] >= 0) & (uv[:, 1] < h))
        image = pycolmap.Image(name=name, camera_id=1, image_id=i + 1)
        image.points2D = pycolmap.Point2DList([pycolmap.Point2D(uv[m]) for m in ok])
        rig = pycolmap.Rigid3d(pycolmap.Rotation3d(pose[:, :3]), pose[:, 3])
        rec.add_image_with_trivial_frame(image, rig)
        for j, m in enumerate(ok):
            obs[int(m)].append((i + 1, j))
    for m, elements in obs.items():
        if len(elements) >= 2:
            track = pycolmap.Track()
            for image_id, idx in elements:
                track.add_element(image_id, idx)
            rec.add_point3D(pts[m], track, np.zeros(3, np.uint8))
    target.mkdir(parents=True)
    rec.write(str(target))


def make_upstream(root: Path, scene: Scene, sparse: bool = True) -> dict[str, Path]:
    """sfm/ (scene without depth, optional sparse/) and consistency/ (scene with depths and masks)."""
    cams = Scene(list(scene.image_names), scene.cam_from_worlds, scene.intrinsics, images=scene.images)
    write_scene(root / "sfm" / "scene", cams)
    if sparse:
        write_sparse(root / "sfm" / "sparse", scene)
    full = Scene(
        list(scene.image_names), scene.cam_from_worlds, scene.intrinsics, depths=scene.depths, masks=scene.depths > 0
    )
    write_scene(root / "consistency" / "scene", full)
    return {"sfm": root / "sfm", "consistency": root / "consistency"}


def run(stage: QualityStage, root: Path, dirs: dict[str, Path], upstream: dict):
    art = root / "artifact"
    art.mkdir(exist_ok=True)
    return stage.process(CLIP, upstream, StageContext(root, art, dirs)), art


def perturbed(scene: Scene, p: Perturbation) -> Scene:
    poses, depths = apply_perturbation(scene.cam_from_worlds, scene.depths, p, np.random.default_rng(0))
    return Scene(list(scene.image_names), poses, scene.intrinsics, images=scene.images, depths=depths)


def test_rules_only_features_from_every_artifact(gt, tmp_path):
    dirs = make_upstream(tmp_path, gt)
    ups = {"sfm": SFM_ROW, "consistency": {"valid_fraction": 0.9}, "prefilter": {"scene_dynamics": "Static"}}
    res, art = run(QualityStage(RULES_ONLY), tmp_path, dirs, ups)
    assert res.status is Status.OK, res.reason
    c = res.columns
    assert set(QUALITY_FEATURES) <= set(c) and set(c) <= set(QUALITY.names)
    pa.Table.from_pylist([c], schema=pa.schema([QUALITY.field(n) for n in c]))  # types fit the schema
    assert c["classifier"] == "none" and c.get("score") is None
    assert c["accept"] is True and c["scene_kind"] == "static" and c["scene_stage"] == "consistency"
    assert c["scene_dir"] == "consistency/scene"
    # upstream statistics copied, sparse tracks read from the COLMAP model
    assert c["sfm_registered_ratio"] == 1.0 and c["sfm_reproj_error"] == 0.6 and c["sfm_track_length"] == 5.5
    assert c["consistency_valid_fraction"] == 0.9
    assert 50 <= c["n_points"] <= 150 and c["track_length_mean"] >= 2.0
    assert c["reproj_error_mean"] is None  # COLMAP stores -1 until errors are computed
    assert c["parallax_median_deg"] > 10.0
    assert c["depth_completeness"] == pytest.approx(float((gt.depths > 0).mean()), abs=1e-6)
    assert c["depth_reproj_relerr"] < 0.01 and c["fov_deg"] == pytest.approx(65.0, abs=0.5)
    saved = json.loads((art / "features.json").read_text())
    assert saved["accept"] is True and set(saved["features"]) == set(QUALITY_FEATURES)
    assert saved["votes"] == {} and saved["rules"] == dict.fromkeys(REASON_CODES_RULES, True)
    again, _ = run(QualityStage(RULES_ONLY), tmp_path, dirs, ups)  # deterministic: a rerun gives the same row
    assert again.columns == c


def test_without_sparse_or_depth_features_are_null(gt, tmp_path):
    cams = Scene(list(gt.image_names), gt.cam_from_worlds, gt.intrinsics)
    write_scene(tmp_path / "sfm" / "scene", cams)
    res, art = run(QualityStage(RULES_ONLY), tmp_path, {"sfm": tmp_path / "sfm"}, {"sfm": {}})
    assert res.status is Status.OK
    for name in ("n_points", "parallax_median_deg", "depth_completeness", "sfm_registered_ratio"):
        assert res.columns[name] is None, name
    assert not math.isnan(res.columns["smooth_trans"])
    # a rule whose input upstream did not report is skipped, not passed
    assert json.loads((art / "features.json").read_text())["rules"]["quality.registered_ratio"] is None


@pytest.mark.parametrize(
    ("row", "needle", "code"),
    [
        ({"registered_ratio": 0.9}, "registered ratio 0.9 < 0.995", "quality.registered_ratio"),
        ({"fov_deg": 150.0}, "field of view 150 deg outside", "quality.fov"),
        ({"distortion_ratio": 0.3}, "distortion ratio 0.3 > 0.1", "quality.distortion_ratio"),
    ],
)
def test_paper_rule_checks_reject(gt, tmp_path, row, needle, code):
    dirs = make_upstream(tmp_path, gt, sparse=False)
    res, art = run(QualityStage(RULES_ONLY), tmp_path, dirs, {"sfm": {**SFM_ROW, **row}})
    assert res.status is Status.REJECTED and needle in res.reason and res.reason_code == code
    assert res.columns["accept"] is False and needle in res.columns["failed_rules"]
    assert json.loads((art / "features.json").read_text())["rules"][code] is False


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory):
    bases = []
    for preset in ("static-orbit", "static-wide"):
        s = render_preset(preset, seed=1, n_frames=12, size=(64, 48)).to_scene()
        bases.append(BaseClip(preset, s.cam_from_worlds, s.intrinsics, s.depths))
    corpus = build_corpus(bases, n=80, seed=1)
    model, _ = train_model({"static": corpus.table("static")}, EnsembleConfig(n_estimators=40), folds=3)
    return save_model(model, tmp_path_factory.mktemp("m") / "model")


def test_model_accepts_clean_and_rejects_jittered(gt, tmp_path, model_dir):
    stage = QualityStage(Config(model_dir=str(model_dir)))
    good, _ = run(stage, tmp_path / "a", make_upstream(tmp_path / "a", gt, sparse=False), {"sfm": SFM_ROW})
    assert good.status is Status.OK, good.reason
    assert good.columns["classifier"] == "ensemble" and good.columns["score"] > 0.7
    assert len(good.columns["model_id"]) == 16
    bad_scene = perturbed(gt, Perturbation(rot_noise_deg=2.0, trans_noise=0.6))
    bad, _ = run(stage, tmp_path / "b", make_upstream(tmp_path / "b", bad_scene, sparse=False), {"sfm": SFM_ROW})
    assert bad.status is Status.REJECTED and bad.columns["score"] < 0.3
    assert bad.reason_code == "quality.classifier"
    assert "classifier score" in bad.reason and "deciding:" in bad.reason
    assert bad.reason.count("=") >= 1  # names at least one deciding feature with its value


def test_the_shipped_model_runs_by_default_and_votes(gt, tmp_path):
    """Config() applies the model shipped in the package: features.json holds one vote per member beside the
    rule results, the score is the members' mean, and a clean reconstruction outscores a jittered copy."""
    from classifiers.io import DEFAULT_MODEL_DIR, model_fingerprint

    assert Config().model_dir == "default"
    stage = QualityStage()
    ups = {"sfm": SFM_ROW, "consistency": {"valid_fraction": 0.3}}
    good, art = run(stage, tmp_path / "a", make_upstream(tmp_path / "a", gt), ups)
    assert good.columns["classifier"] == "ensemble" and good.columns["model_id"] == model_fingerprint(DEFAULT_MODEL_DIR)
    saved = json.loads((art / "features.json").read_text())
    assert list(saved["votes"]) == ["xgboost", "random_forest", "catboost"]
    probs = [v["p_good"] for v in saved["votes"].values()]
    assert all(0.0 <= p <= 1.0 for p in probs) and saved["score"] == pytest.approx(np.mean(probs))
    assert saved["rules"] == dict.fromkeys(REASON_CODES_RULES, True)
    jittered = perturbed(gt, Perturbation(rot_noise_deg=3.0, trans_noise=0.8, depth_noise=0.2))
    bad, _ = run(stage, tmp_path / "b", make_upstream(tmp_path / "b", jittered), ups)
    assert bad.columns["score"] < good.columns["score"]


def test_dynamic_clip_needs_a_dynamic_model(gt, tmp_path, model_dir):
    stage = QualityStage(Config(model_dir=str(model_dir)))
    dirs = make_upstream(tmp_path, gt, sparse=False)
    with pytest.raises(NotTrainedError, match="dynamic"):
        run(stage, tmp_path, dirs, {"sfm": SFM_ROW, "prefilter": {"scene_dynamics": "Dynamic"}})
    res, _ = run(stage, tmp_path, dirs, {"sfm": SFM_ROW, "prefilter": {"scene_dynamics": "Static"}})
    assert res.columns["scene_kind"] == "static"


def test_missing_scene_is_a_typed_error(tmp_path):
    from stages.quality.inputs import QualityInputError

    (tmp_path / "sfm").mkdir()
    with pytest.raises(QualityInputError):
        run(QualityStage(RULES_ONLY), tmp_path, {"sfm": tmp_path / "sfm"}, {})


def test_retraining_into_the_same_model_dir_changes_the_config_hash(model_dir, tmp_path):
    """The model's content is part of the quality stage's identity: replacing the files under the same
    model_dir must rerun the stage (a new config hash), the same files must not."""
    import shutil

    from annotate.runner.driver import stage_hash
    from classifiers.io import ModelFormatError, model_fingerprint

    copy = tmp_path / "model"
    shutil.copytree(model_dir, copy)
    before = stage_hash(QualityStage(Config(model_dir=str(copy))), {"sfm": "h"})
    assert before == stage_hash(QualityStage(Config(model_dir=str(copy))), {"sfm": "h"})
    assert model_fingerprint(copy) == model_fingerprint(model_dir)  # content, not path
    forest = next(copy.rglob("random_forest.skops"))
    forest.write_bytes(forest.read_bytes() + b"\0")
    assert stage_hash(QualityStage(Config(model_dir=str(copy))), {"sfm": "h"}) != before
    assert stage_hash(QualityStage(Config()), {"sfm": "h"}) != before
    with pytest.raises(ModelFormatError):
        model_fingerprint(tmp_path / "nothing")
