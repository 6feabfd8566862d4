"""ingest -> matches -> sfm on the real shared cases and the synthetic acceptance presets, scored with the
evaluation protocol (camera AUC over all frame pairs of the sampled frames). Slow: a few minutes in all.

A ``masks`` stage is needed for dynamic-people; until the real one exists (stages/masks/stage.py), this module
registers a stand-in named "masks" that copies GT dynamic masks (``gt_root/<clip stem>/dynamic_masks``)."""

from __future__ import annotations

import importlib.util
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import pyarrow as pa
import pytest

from stages.base import Stage, StageConfig, StageResult
from stages.registry import register
from stages.sfm.stage import MAPPER_CHECKS

REAL_MASKS = importlib.util.find_spec("stages.masks.stage") is not None

if not REAL_MASKS:
    from manifests.schema import register_schema

    GT_MASKS = register_schema("masks", [pa.field("masked_fraction", pa.float64()), pa.field("backend", pa.string())])

    @dataclass(frozen=True)
    class GtMasksConfig(StageConfig):
        backend: str = "gt"  #: only "gt": copy GT dynamic masks
        gt_root: str = ""  #: root holding <clip stem>/dynamic_masks/NNNNN.png

    @register
    class GtMasksStage(Stage):
        name = "masks"
        requires = ("ingest",)
        Config = GtMasksConfig
        schema = GT_MASKS

        def process(self, clip, upstream, ctx):
            src = Path(self.config.gt_root) / Path(clip.source).stem / "dynamic_masks"
            frames = json.loads((ctx.upstream_dir("ingest") / "frames.json").read_text())
            (ctx.artifact_dir / "masks").mkdir()
            fr = []
            for f in frames:
                m = cv2.imread(str(src / f"{int(f['source']):05d}.png"), cv2.IMREAD_GRAYSCALE)
                cv2.imwrite(str(ctx.artifact_dir / "masks" / f["name"]), m)
                fr.append(float((m > 127).mean()))
            return StageResult(columns={"masked_fraction": float(np.mean(fr)), "backend": "gt"})


def run_case(workdir: Path, source: Path, configs: dict, stages: str = "ingest,matches,sfm"):
    from annotate.inputs import parse_list
    from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select
    from annotate.runner.driver import Driver
    from manifests.parquet_io import read_latest

    lst = workdir.parent / f"{workdir.name}.txt"
    lst.write_text(f"{source}\n")
    plugins = () if REAL_MASKS else (__name__,)
    pipeline = configured_pipeline(RunConfig(stages=configs, plugins=plugins))
    Driver(pipeline, select(stages, pipeline), workdir, make_executor("local", 0)).run(parse_list(lst))
    return {s: read_latest(workdir, s).to_pylist() for s in stages.split(",")}


def score(workdir: Path, row: dict, gt):
    from annotate.evaluation import evaluate_scene
    from stages.common.layout import read_scene

    frames = json.loads(next((workdir / "clips").glob("*/ingest-*/frames.json")).read_text())
    pred = read_scene(workdir / row["artifact_dir"] / "scene", load_images=False)
    return evaluate_scene(pred, gt, universe=[f["source"] for f in frames])


# case -> (image folder, extra configs, min AUC@3, min AUC@30, max focal-length error %). The temple's bound is
# looser: its narrow field of view lets the radial distortion and the focal length trade off; fox is scored
# against its COLMAP reference, KITTI's focal length is its calib.txt's (measured: docs/benchmarks.md).
REAL = {
    "strecha_fountain_p11": ("images", {}, 60.0, 95.0, 0.5),
    # its lens has a 24 deg field of view: the paper's [30, 120] deg check would reject it by design
    "middlebury_mvs_temple_sparse_ring": ("images", {"sfm": {"min_fov_deg": 20.0}}, 60.0, 95.0, 2.0),
    # forward driving: the focal length is unobservable (test_forward_driving_without_calibration_...); the
    # case's calib.txt comes with the images and ingest reads it
    "kitti_odometry_seq_a": ("image_l", {}, 60.0, 95.0, 0.5),
    "instant_ngp_fox": ("images", {}, None, 95.0, 1.0),  # a COLMAP reference, not GT
}


@pytest.mark.slow
@pytest.mark.parametrize("case", list(REAL))
def test_real_case_is_fully_registered_and_accurate(shared_data, tmp_path, case):
    from annotate.gt import ReaderOptions, read_gt

    folder, configs, min3, min30, max_focal_err = REAL[case]
    rows = run_case(tmp_path / "w", shared_data / case / folder, configs)
    (row,) = rows["sfm"]
    assert row["status"] == "ok", (row["reason"], row["error"])
    assert row["registered_ratio"] == 1.0
    assert row["intrinsics_source"] == ("input" if case.startswith("kitti") else "estimated")
    m = score(tmp_path / "w", row, read_gt(shared_data / case, options=ReaderOptions(load_images=False)))
    assert m.auc30 >= min30
    if min3 is not None:
        assert m.auc3 >= min3
    assert m.focal_error_pct is not None and m.focal_error_pct < max_focal_err, m.focal_error_pct


@pytest.mark.slow
def test_a_slow_walk_is_mapped_on_keyframes_and_stays_accurate(shared_data, tmp_path):
    """ICL-NUIM's living room, 64 frames of a slow walk: the incremental mapper maps keyframes (at most half
    the frames) and registers the others against them, as accurately as mapping every frame does
    (docs/benchmarks.md, "Keyframes")."""
    from annotate.gt import ReaderOptions, read_gt

    case = "icl_nuim_livingroom1_clean_open3d"
    rows = run_case(tmp_path / "w", shared_data / case / "image", {})
    (row,) = rows["sfm"]
    assert row["status"] == "ok", row["reason"]
    assert row["registered_ratio"] == 1.0 and row["mapper"] == "incremental"
    assert 10 <= row["n_keyframes"] <= row["n_frames"] // 2
    m = score(tmp_path / "w", row, read_gt(shared_data / case, options=ReaderOptions(load_images=False)))
    assert m.auc3 >= 94.0 and m.auc30 >= 99.0
    assert m.focal_error_pct < 1.5, m.focal_error_pct


@pytest.mark.slow
@pytest.mark.skipif(not REAL_MASKS, reason="needs the masks stage (movers trigger the cross-check)")
def test_a_witness_mapper_that_fails_on_one_seed_gets_another(shared_data, tmp_path):
    """KITTI as the acceptance run takes it (24 frames at 480 px; the pre-filter reads the street as Dynamic,
    so the other mapper must confirm the model). The incremental mapper on RANSAC seed 0 returns a wrong
    model and its pair consistency says so; the global model, which is right, is then confirmed by the
    witness run again on seed 1 instead of being rejected for want of a witness."""
    from annotate.gt import ReaderOptions, read_gt

    configs = {"ingest": {"max_frames": 24, "max_side": 480}}
    rows = run_case(
        tmp_path / "w", shared_data / "kitti_odometry_seq_a" / "image_l", configs, "ingest,prefilter,masks,matches,sfm"
    )
    (row,) = rows["sfm"]
    assert row["movers"] is True
    assert row["status"] == "ok", row["reason"]
    assert row["mapper_agreement"] >= 0.9
    gt = read_gt(shared_data / "kitti_odometry_seq_a", options=ReaderOptions(load_images=False))
    m = score(tmp_path / "w", row, gt)
    assert m.auc3 >= 90.0 and m.registered_fraction == 1.0


@pytest.mark.slow
def test_forward_driving_without_calibration_is_rejected_for_its_focal_length(shared_data, tmp_path):
    """KITTI drives straight ahead: bundle adjustment fits the frames equally well (median error within 1 %)
    with the focal length anywhere from 0.67x to 2x, so whatever it returns is arbitrary. Without its
    calib.txt (``sfm.intrinsics = "estimate"``) the run must reject the clip for it rather than export wrong
    intrinsics and depth. The covariance's focal value does not see it: it counts the noise only, and a 25 %
    wrong focal length raises the median error by less than systematic errors can."""
    rows = run_case(
        tmp_path / "w", shared_data / "kitti_odometry_seq_a" / "image_l", {"sfm": {"intrinsics": "estimate"}}
    )
    (row,) = rows["sfm"]
    assert row["registered_ratio"] == 1.0 and row["intrinsics_source"] == "estimated"
    assert row["status"] == "rejected" and row["failed_check"] == "focal_sensitivity", row["reason"]
    assert row["focal_sensitivity"] < 1.05
    assert row["focal_uncertainty_pct"] > 0.1  # recorded, and under its bound: see the docstring


def _pycolmap_collection(images: Path, tmp: Path):
    """pycolmap's own pipeline on a photo collection at full resolution: SIFT with one camera per image,
    exhaustive matching, incremental mapping; the largest model. Single-threaded and seeded throughout
    (COLMAP's geometric verification seeds from the clock by default), so the reference is the same every
    run: unseeded runs registered all 10 photos in eight runs and fewer in one."""
    import pycolmap

    tmp.mkdir()
    pycolmap.set_random_seed(0)
    extraction = pycolmap.FeatureExtractionOptions()
    extraction.num_threads = 1
    pycolmap.extract_features(
        tmp / "db.db", images, camera_mode=pycolmap.CameraMode.PER_IMAGE, extraction_options=extraction
    )
    matching = pycolmap.FeatureMatchingOptions()
    matching.num_threads = 1
    verification = pycolmap.TwoViewGeometryOptions()
    verification.ransac.random_seed = 0
    pycolmap.match_exhaustive(tmp / "db.db", matching_options=matching, verification_options=verification)
    opts = pycolmap.IncrementalPipelineOptions()
    opts.random_seed, opts.num_threads = 0, 1
    models = pycolmap.incremental_mapping(tmp / "db.db", images, tmp, opts)
    return max(models.values(), key=lambda r: r.num_reg_images())


@pytest.mark.slow
def test_photo_collection_gets_one_camera_per_photo_and_agrees_with_colmap(shared_data, tmp_path):
    """Ten tourist photos of one landmark, of eight sizes, from different cameras (no ground truth). With one
    camera per photo every one registers at 640 px, and the model agrees with pycolmap's own full-resolution
    reconstruction (seeded, so that the reference is the same every run: unseeded pycolmap runs differ among
    themselves in the telephoto photos' focal lengths).

    Two of the photos are telephoto shots (a 20 deg field of view): the paper's [30, 120] deg check rejects the
    collection by default, so this run allows 15 deg; the default run must name that check. One shared camera
    (``sfm.cameras = "shared"``) cannot fit photos of several sizes and is rejected by ``uniform_size``."""
    import pycolmap

    images = shared_data / "multiview_sacre_coeur_hloc" / "mapping"
    # one thread: the telephoto photos' focal lengths are weakly held, and on 2 threads (adjustments summed in
    # a varying order) an occasional run puts their median outside the bound below
    rows = run_case(
        tmp_path / "w", images, {"sfm": {"min_fov_deg": 15.0, "num_threads": 1}}, "ingest,prefilter,masks,matches,sfm"
    )
    assert rows["prefilter"][0]["status"] == "ok", rows["prefilter"][0]["reason"]
    if REAL_MASKS:  # photos of 8 sizes: people boxes only, no frame-to-frame motion masks
        assert rows["masks"][0]["status"] == "ok", rows["masks"][0]["error"]
        assert rows["masks"][0]["masked_fraction"] < 0.2
    (row,) = rows["sfm"]
    assert row["status"] == "ok", (row["reason"], row["error"])
    assert row["n_cameras"] == row["n_frames"] == row["n_registered"] == 10
    # one photo's observations fix each focal length: held less firmly than a clip's shared one, and under
    # the 3 % bound
    assert 0.1 < row["focal_uncertainty_pct"] < 3.0
    assert 30.0 <= row["fov_deg"] <= 120.0  # every camera passes: the median of the ten

    w = tmp_path / "w"
    frames = {f["name"]: f for f in json.loads(next((w / "clips").glob("*/ingest-*/frames.json")).read_text())}
    ours = pycolmap.Reconstruction(str(w / row["artifact_dir"] / "sparse"))
    ref = _pycolmap_collection(images, tmp_path / "pycolmap")
    assert ref.num_reg_images() == 10
    rot, focal = {}, {}
    for im in ours.images.values():
        src = frames[im.name]["source"]
        rot[src] = im.cam_from_world().rotation.matrix()
        focal[src] = ours.cameras[im.camera_id].params[0] / frames[im.name]["scale"]  # at the source size
    ref_rot = {im.name: im.cam_from_world().rotation.matrix() for im in ref.images.values() if im.has_pose}
    ref_focal = {im.name: ref.cameras[im.camera_id].params[0] for im in ref.images.values()}
    names = sorted(rot)
    errs = [
        np.degrees(np.arccos(np.clip((np.trace(rot[b] @ rot[a].T @ (ref_rot[b] @ ref_rot[a].T).T) - 1) / 2, -1, 1)))
        for k, a in enumerate(names)
        for b in names[k + 1 :]
    ]
    assert max(errs) < 1.0
    # the telephoto photos' focal lengths are weakly held, in pycolmap's own unseeded runs too
    ratios = np.array([focal[n] / ref_focal[n] for n in names])
    assert abs(np.median(ratios) - 1) < 0.02 and np.max(np.abs(ratios - 1)) < 0.08

    default = run_case(tmp_path / "d", images, {})["sfm"][0]
    assert default["status"] == "rejected" and default["failed_check"] == "fov_deg", default["reason"]
    assert 15.0 <= default["failed_value"] < 30.0  # the telephoto photo, the one farthest out of range
    shared = run_case(tmp_path / "s", images, {"sfm": {"cameras": "shared"}})["sfm"][0]
    assert shared["status"] == "rejected" and shared["failed_check"] == "uniform_size", shared["reason"]
    assert shared["failed_value"] >= 2


def _photo_collection(clip, out: Path):
    """Every third frame of a rendered clip as a photo collection of three sizes: as rendered (320 x 240),
    resized by 0.75, and centre-cropped to 200 x 240; and its GT scene (sources = photo file names)."""
    from stages.common.geometry import scale_intrinsics
    from stages.common.layout import Scene, read_scene, write_scene

    gt = read_scene(clip.gt, load_depths=False)
    (out / "photos").mkdir(parents=True)
    names, poses, ks = [], [], []
    for q in range(0, len(gt), 3):
        img, k = gt.images[q], gt.intrinsics[q].copy()
        h, w = img.shape[:2]
        if (q // 3) % 3 == 1:
            img = cv2.resize(img, (round(0.75 * w), round(0.75 * h)), interpolation=cv2.INTER_AREA)
            k = scale_intrinsics(k, img.shape[1] / w, img.shape[0] / h)
        elif (q // 3) % 3 == 2:
            x0 = (w - 200) // 2
            img = img[:, x0 : x0 + 200]
            k[0, 2] -= x0
        names.append(f"photo_{q:03d}.png")
        cv2.imwrite(str(out / "photos" / names[-1]), cv2.cvtColor(img, cv2.COLOR_RGB2BGR))
        poses.append(gt.cam_from_worlds[q])
        ks.append(k)
    write_scene(out / "gt", Scene(names, np.array(poses), np.array(ks), sources=names))
    return out / "photos", read_scene(out / "gt", load_images=False, load_depths=False)


@pytest.fixture(scope="module")
def synth(tmp_path_factory):
    from annotate.synth.writer import synth_clip

    root = tmp_path_factory.mktemp("synth")
    for name in ("static-orbit", "static-forward", "dynamic-people", "repetitive"):
        synth_clip(root, name, seed=0)
    return root


@pytest.mark.slow
def test_synthetic_photo_collection_of_three_sizes_is_accurate(synth, tmp_path):
    """12 rendered views of the static-orbit room as an unordered folder of photos of three sizes (two image
    sizes and a crop): one camera per photo, every one registered, poses and per-photo focal lengths right.
    The feed-forward slot takes one camera per photo too."""
    from annotate.evaluation import evaluate_scene
    from annotate.synth.writer import synth_clip
    from stages.common.layout import read_scene

    photos, gt = _photo_collection(synth_clip(synth, "static-orbit", seed=0), tmp_path / "c")
    rows = run_case(tmp_path / "w", photos, {})
    (row,) = rows["sfm"]
    assert row["status"] == "ok", (row["reason"], row["error"])
    assert row["n_cameras"] == row["n_registered"] == 12
    pred = read_scene(tmp_path / "w" / row["artifact_dir"] / "scene", load_images=False)
    m = evaluate_scene(pred, gt, universe=list(gt.sources))
    assert m.auc3 >= 90.0 and m.auc30 >= 98.0
    k_gt = {s: k for s, k in zip(gt.sources, gt.intrinsics, strict=True)}
    rel = [abs(k[0, 0] / k_gt[s][0, 0] - 1) for s, k in zip(pred.sources, pred.intrinsics, strict=True)]
    assert max(rel) < 0.03

    # the initialiser slot with one camera per photo: GT poses and intrinsics given, points triangulated
    ref = {"initialiser": "reference", "init": "always", "intrinsics": "reference"}
    (row,) = run_case(tmp_path / "ff", photos, {"sfm": {**ref, "reference_root": str(tmp_path / "c" / "gt")}})["sfm"]
    assert row["status"] == "ok", (row["reason"], row["error"])
    assert row["n_cameras"] == 12 and row["init"] == "feed-forward:reference"
    pred = read_scene(tmp_path / "ff" / row["artifact_dir"] / "scene", load_images=False)
    np.testing.assert_allclose(pred.intrinsics, [k_gt[s] for s in pred.sources], atol=1e-6)
    assert evaluate_scene(pred, gt, universe=list(gt.sources)).auc3 >= 99.0


@pytest.mark.slow
def test_forward_motion_is_accurate_or_rejected(synth, tmp_path):
    """Forward motion down a street: focal length and depth trade off, and BA lands anywhere between
    1.3x and 2x the true focal length with the same reprojection error. The focal-sensitivity check must
    reject that rather than pass wrong poses; an accepted model must be accurate."""
    from stages.common.layout import read_scene

    rows = run_case(tmp_path / "w", synth / "videos" / "static-forward.mp4", {})
    (row,) = rows["sfm"]
    if row["status"] == "ok":
        gt = read_scene(synth / "gt" / "static-forward", load_images=False, load_depths=False)
        assert score(tmp_path / "w", row, gt).auc3 >= 80
        return
    assert row["status"] == "rejected", (row["status"], row["error"])
    if row["failed_check"] == "focal_sensitivity":  # a complete, self-consistent model with an arbitrary focal
        assert row["focal_sensitivity"] < 1.05  # clearly unobservable, not a borderline call
        # the covariance sees it too, if less firmly: 1.9-4.4 % over runs (two-thread mappers), against
        # 0.03-0.13 % for the accepted clips
        assert row["focal_uncertainty_pct"] > 0.5
    elif row["failed_check"] == "registered_ratio":  # the mappers gave up (lossless render: 2 of 24 frames)
        assert row["registered_ratio"] < 0.995, row["reason"]
    elif row["failed_check"] == "fov_deg":  # the same arbitrary focal, this time beyond the FoV bounds
        assert not 30.0 <= row["fov_deg"] <= 120.0, row["reason"]
    else:  # the 2-thread mappers are not bit-reproducible; another model may fail another check first
        assert row["failed_check"] in MAPPER_CHECKS, row["reason"]


@pytest.mark.slow
def test_forward_motion_with_its_calibration_beside_the_video_is_accepted_and_accurate(synth, tmp_path):
    """The same clip with ``static-forward.mp4.intrinsics.json`` (the renderer's K) beside it: ingest reads the
    calibration, sfm holds it fixed, and the clip that is rejected without it is exported, every frame
    registered."""
    from stages.common.layout import read_scene

    gt = read_scene(synth / "gt" / "static-forward", load_images=False, load_depths=False)
    video = tmp_path / "static-forward.mp4"
    shutil.copy(synth / "videos" / "static-forward.mp4", video)
    k = gt.intrinsics[0]
    h, w = read_scene(synth / "gt" / "static-forward", load_depths=False).images[0].shape[:2]
    (tmp_path / "static-forward.mp4.intrinsics.json").write_text(
        json.dumps({"fx": k[0, 0], "fy": k[1, 1], "cx": k[0, 2], "cy": k[1, 2], "width": w, "height": h})
    )
    (row,) = run_case(tmp_path / "w", video, {})["sfm"]
    assert row["status"] == "ok", (row["reason"], row["error"])
    assert row["intrinsics_source"] == "input" and row["focal_px"] == pytest.approx(k[0, 0], rel=0.02)
    m = score(tmp_path / "w", row, gt)
    assert m.auc3 >= 80 and m.registered_fraction == 1.0


@pytest.fixture(scope="module")
def dynamic_people_gt_masked(synth, tmp_path_factory):
    """dynamic-people through ingest, masks (GT), matches and sfm: (sfm row, metrics or None)."""
    from stages.common.layout import read_scene

    w = tmp_path_factory.mktemp("dyn-gt") / "w"
    masks_cfg = {"backend": "gt", "gt_root": str(synth / "gt")}
    rows = run_case(w, synth / "videos" / "dynamic-people.mp4", {"masks": masks_cfg}, "ingest,masks,matches,sfm")
    (mrow,) = rows["matches"]
    assert mrow["masked"]
    (row,) = rows["sfm"]
    if row["status"] != "ok":
        return row, None
    return row, score(w, row, read_scene(synth / "gt" / "dynamic-people", load_images=False, load_depths=False))


@pytest.mark.slow
def test_dynamic_people_with_gt_masks_is_exported_accurately(dynamic_people_gt_masked):
    """With the movers masked exactly, dynamic-people is a static scene to the mapper. A few of its verified
    matches are 1-4 px wrong, and a squared-loss bundle adjustment lets them bend every translation direction
    and lengthen the focal length; the robust final refinement drops them (docs/benchmarks.md, "Measurements
    behind settings")."""
    row, m = dynamic_people_gt_masked
    assert row["status"] == "ok", (row["reason"], row["error"])
    assert m.auc3 >= 90 and m.auc30 >= 98, (m.auc3, m.auc30)
    assert m.focal_error_pct < 0.5, m.focal_error_pct
    assert 0.0 < row["refine_dropped_share"] < 0.15


@pytest.mark.slow
@pytest.mark.skipif(not REAL_MASKS, reason="needs the real masks stage")
def test_dynamic_people_with_motion_masks_is_accurate_or_rejected(synth, tmp_path):
    """The default pipeline's view of dynamic-people: motion masks that miss most movers, whose flow runs
    along the epipolar lines. The incremental model can then have every rotation right and its translation
    directions bent; with movers seen, the other mapper cross-checks the model. Whatever the model, it must be
    accurate or rejected, never exported bent (the mappers run on 2 threads and are not bit-reproducible, so the test
    asserts the outcome, not which model won)."""
    from stages.common.layout import read_scene

    rows = run_case(tmp_path / "w", synth / "videos" / "dynamic-people.mp4", {}, "ingest,masks,matches,sfm")
    (row,) = rows["sfm"]
    assert rows["masks"][0]["masked_fraction"] >= 0.005 and row["movers"] is True
    if row["status"] == "ok":
        gt = read_scene(synth / "gt" / "dynamic-people", load_images=False, load_depths=False)
        m = score(tmp_path / "w", row, gt)
        # the acceptance run's bar for an exported clip (AUC@30 >= 95) and the real cases' AUC@3 bar
        assert m.auc3 >= 60 and m.auc30 >= 95, (m.auc3, m.auc30)
    else:
        assert row["status"] == "rejected" and row["failed_check"] is not None, (row["status"], row["error"])


@pytest.mark.slow
def test_bent_model_that_passes_pair_consistency_is_stopped_by_the_mapper_cross_check(synth, tmp_path):
    """dynamic-people without masks and with KLT re-alignment at 1 px: the incremental mapper's camera path
    can be bent by the unmasked movers. Pair consistency catches such a model, so the test loosens that check
    to 0.5 to provoke the case where nothing else would: every other check passes, and only the global
    mapper's model of the same matches disagrees with it. It must be accurate or rejected by a check that
    describes a wrong model."""
    from stages.common.layout import read_scene

    rows = run_case(
        tmp_path / "w",
        synth / "videos" / "dynamic-people.mp4",
        {"matches": {"klt_anchor_threshold": 1.0}, "sfm": {"min_pair_consistency": 0.5}},
    )
    (row,) = rows["sfm"]
    assert row["movers"] is False  # no masks stage, no pre-filter: only the witnesses can ask for a second opinion
    if row["status"] == "ok":
        m = score(
            tmp_path / "w", row, read_scene(synth / "gt" / "dynamic-people", load_images=False, load_depths=False)
        )
        assert m.auc3 >= 60 and m.auc30 >= 95, (m.auc3, m.auc30)
        if row["pair_consistency"] < 0.95:  # the cross-check ran and agreed
            assert row["mapper_agreement"] >= 0.9
    elif row["failed_check"] == "mapper_agreement":
        assert row["mapper_agreement"] < 0.9 and row["pair_consistency"] >= 0.5
    else:
        assert row["status"] == "rejected" and row["failed_check"] in MAPPER_CHECKS, row["reason"]


@pytest.mark.slow
def test_shuffled_repetitive_clip_is_not_accepted_with_wrong_poses(synth, tmp_path):
    """Frames of the repetitive preset in a shuffled order, given as an ordered folder: the model that comes out
    must be rejected by a check unless its poses are right."""
    from stages.common.layout import read_scene

    folder = tmp_path / "repetitive"
    folder.mkdir()
    src = sorted((synth / "frames" / "repetitive").glob("*.png"))
    order = np.random.default_rng(0).permutation(len(src))
    for k, i in enumerate(order):
        shutil.copy(src[i], folder / f"{k:05d}.png")
    rows = run_case(tmp_path / "w", folder, {"matches": {"order": "temporal"}})
    (row,) = rows["sfm"]
    if row["status"] == "ok":
        gt = read_scene(synth / "gt" / "repetitive", load_images=False, load_depths=False)
        gt.sources = [f"{int(order.tolist().index(s)):05d}.png" for s in gt.sources]
        m = score(tmp_path / "w", row, gt)
        assert m.auc30 >= 90
    else:
        assert row["failed_check"] is not None or row["status"] == "rejected"


def _stereo_pair(shared_data: Path, tmp: Path, calibrated: bool) -> Path:
    """The Middlebury motorcycle pair as Middlebury ships a pair: a folder of its two images (links to the
    shared files) with, when ``calibrated``, a ``calib.txt`` written from the case's ``gt/calib.json``
    (cam1's cx is cam0's plus doffs)."""
    case = shared_data / "middlebury2014_motorcycle_stereo"
    folder = tmp / "motorcycle"
    folder.mkdir()
    for image in sorted((case / "images").glob("*.png")):
        (folder / image.name).symlink_to(image)
    if calibrated:
        from stages.common.calib_files import format_middlebury_calib, middlebury_calib_from_json

        c = middlebury_calib_from_json(json.loads((case / "gt" / "calib.json").read_text()))
        (folder / "calib.txt").write_text(format_middlebury_calib(c))
    return folder


@pytest.mark.slow
def test_calibrated_stereo_pair_is_reconstructed_and_its_depth_is_accurate(shared_data, tmp_path):
    """Two frames: COLMAP's mappers keep no model of them; the two-view path does (essential matrix with
    the given cameras, one per image, triangulation, bundle adjustment), and the whole pipeline exports
    depth on it. The pair needs a K per image: with cam0's K for both (cx off by ``doffs`` for the right
    one) every check passes too, with depth several times worse, because a rectified pair fits a
    projectively distorted scene just as well."""
    from annotate.evaluation import evaluate_scene
    from annotate.gt import read_gt
    from stages.common.layout import read_scene

    stages = "ingest,matches,sfm,mvs,consistency"
    rows = run_case(tmp_path / "w", _stereo_pair(shared_data, tmp_path, calibrated=True), {}, stages)
    (row,) = rows["sfm"]
    assert row["status"] == "ok", (row["reason"], row["error"])
    assert row["mapper"] == "two-view" and row["intrinsics_source"] == "input" and row["n_cameras"] == 2
    assert row["n_registered"] == 2 and row["n_points"] > 500 and row["mean_reprojection_error"] < 0.5
    gt = read_gt(shared_data / "middlebury2014_motorcycle_stereo")  # with its depth
    m = score(tmp_path / "w", row, gt)
    assert m.auc3 >= 95.0
    (cons,) = rows["consistency"]
    assert cons["status"] == "ok", cons["reason"]
    pred = read_scene(tmp_path / "w" / cons["artifact_dir"] / "scene", load_images=False)
    frames = json.loads(next((tmp_path / "w" / "clips").glob("*/ingest-*/frames.json")).read_text())
    d = evaluate_scene(pred, gt, universe=[f["source"] for f in frames])
    assert d.delta125 >= 99.5 and d.absrel <= 0.01 and d.valid_fraction >= 0.35


@pytest.mark.slow
def test_uncalibrated_stereo_pair_is_rejected_for_its_focal_length(shared_data, tmp_path):
    """A rectified pair's fundamental matrix does not depend on the focal length at all: without the
    calibration the clip must be rejected, not exported with a guessed focal length."""
    rows = run_case(tmp_path / "w", _stereo_pair(shared_data, tmp_path, calibrated=False), {})
    (row,) = rows["sfm"]
    assert row["mapper"] == "two-view" and row["intrinsics_source"] == "estimated"
    assert row["status"] == "rejected" and row["failed_check"] == "focal_sensitivity", row["reason"]
