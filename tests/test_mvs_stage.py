"""The mvs stage (and consistency after it) on synthetic scenes with GT cameras as the sfm scene: artifacts,
schema, accuracy against exact GT depth, movers never valid, bad input, the colmap backend's typed error,
sparse-model view selection, and the whole pipeline through the Driver."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import cv2
import numpy as np
import pycolmap
import pytest

from annotate.evaluation import evaluate_scene
from annotate.synth.clip import render_preset
from manifests.schema import get_schema
from stages.base import ClipInput, ConfigError, StageContext, Status
from stages.common.layout import Scene, read_scene, write_scene
from stages.consistency.stage import ConsistencyStage
from stages.mvs.colmap_backend import ColmapUnavailableError, read_colmap_array
from stages.mvs.stage import MVSStage
from stages.mvs.views import SparsePoints, ViewOptions, depth_ranges_sparse, read_sparse, select_sources_sparse

#: A light schedule so the tests stay fast; accuracy figures at the defaults are in benchmarks/bench_mvs.py.
FAST = {"levels": 2, "coarse_iterations": 4, "fine_iterations": 2, "num_sources": 3, "threads": 1}
CLIP = ClipInput("clip", "src")


@pytest.fixture(scope="module")
def people() -> Scene:
    return render_preset("dynamic-people", seed=0, n_frames=10, size=(160, 120)).to_scene()


def _sfm_dir(root: Path, gt: Scene) -> Path:
    inp = Scene(gt.image_names, gt.cam_from_worlds, gt.intrinsics, images=gt.images, sources=gt.sources)
    write_scene(root / "sfm" / "scene", inp)
    return root / "sfm"


def _masks_dir(root: Path, gt: Scene) -> Path:
    d = root / "masks" / "masks"
    d.mkdir(parents=True)
    for name, m in zip(gt.image_names, gt.dynamic_masks, strict=True):
        cv2.imwrite(str(d / name), np.where(m, 255, 0).astype(np.uint8))
    return root / "masks"


def _ctx(root: Path, name: str, up: dict[str, Path]) -> StageContext:
    (root / name).mkdir()
    return StageContext(root, root / name, up)


def test_mvs_then_consistency_on_a_dynamic_scene(tmp_path: Path, people: Scene) -> None:
    up = {"sfm": _sfm_dir(tmp_path, people), "masks": _masks_dir(tmp_path, people)}
    res = MVSStage(MVSStage.Config.from_dict(FAST)).process(CLIP, {}, _ctx(tmp_path, "mvs", up))
    assert res.status == Status.OK
    cols = res.columns
    assert set(cols) <= {f.name for f in get_schema("mvs")}
    assert cols["backend"] == "patchmatch" and cols["device"] == "cpu" and cols["view_selection"] == "cameras"
    assert cols["n_with_depth"] == 10 and cols["mean_sources"] == pytest.approx(3.0)
    assert cols["depth_min"] < 2.7 and cols["depth_max"] > 21.1  # GT z-depth spans 2.70-21.1 m
    mvs = read_scene(tmp_path / "mvs" / "scene")
    assert mvs.image_names == people.image_names and mvs.depths is not None and mvs.depths.shape == (10, 120, 160)
    assert not (mvs.depths[people.dynamic_masks] > 0).any()  # movers get no depth
    dense = np.load(tmp_path / "mvs" / "dense" / "00000.npz")
    assert dense["normal"].shape == (120, 160, 3) and dense["cost"].shape == (120, 160)
    plan = json.loads((tmp_path / "mvs" / "views.json").read_text())
    assert len(plan) == 10 and len(plan[0]["sources"]) == 3
    raw = evaluate_scene(dataclasses.replace(mvs, masks=mvs.depths > 0), people)
    assert raw.delta125 > 95.0 and raw.valid_fraction > 0.25

    up["mvs"] = tmp_path / "mvs"
    res2 = ConsistencyStage().process(CLIP, {}, _ctx(tmp_path, "cons", up))
    assert res2.status == Status.OK
    out = read_scene(tmp_path / "cons" / "scene")
    assert out.masks is not None and not (out.masks & people.dynamic_masks).any()
    m = evaluate_scene(out, people)
    assert m.delta125 >= 99.0 and m.absrel < 0.02
    assert m.valid_fraction >= 0.25
    assert res2.columns["valid_fraction"] == pytest.approx(float(out.masks.mean()))
    assert res2.columns["frame_valid_min"] <= res2.columns["frame_valid_median"] <= res2.columns["frame_valid_max"]


def test_one_frame_is_rejected_and_configs_are_checked(tmp_path: Path, people: Scene) -> None:
    one = dataclasses.replace(
        people,
        image_names=people.image_names[:1],
        cam_from_worlds=people.cam_from_worlds[:1],
        intrinsics=people.intrinsics[:1],
        images=people.images[:1],
        depths=None,
        masks=None,
        dynamic_masks=None,
        sources=None,
    )
    res = MVSStage().process(CLIP, {}, _ctx(tmp_path, "mvs", {"sfm": _sfm_dir(tmp_path, one)}))
    assert res.status == Status.REJECTED and "at least 2" in (res.reason or "")
    with pytest.raises(ConfigError):
        MVSStage.Config.from_dict({"windw_radius": 3})
    with pytest.raises(ValueError):
        MVSStage.Config(depth_min=5.0, depth_max=1.0)
    with pytest.raises(ConfigError):
        MVSStage.Config.from_dict({"backend": "openmvs"})


def test_granted_threads_change_no_output(tmp_path: Path) -> None:
    """The local pool may grant the stage any number of threads: its artifacts are the same bytes."""
    import torch

    scene = render_preset("static-orbit", seed=0, n_frames=4, size=(96, 72)).to_scene()
    up = {"sfm": _sfm_dir(tmp_path, scene)}
    stage = MVSStage(MVSStage.Config.from_dict(FAST))
    granted = stage.with_threads(3)
    assert stage.max_cpus() == float("inf") and granted.config.threads == 3
    assert stage.with_threads(1) is stage and granted.task_resources().cpus == 3.0
    before = torch.get_num_threads()
    try:
        for name, st in (("one", stage), ("three", granted)):
            assert st.process(CLIP, {}, _ctx(tmp_path, name, up)).status == Status.OK
    finally:
        torch.set_num_threads(before)
    files = sorted(p.relative_to(tmp_path / "one") for p in (tmp_path / "one").rglob("*") if p.is_file())
    assert any(f.parts[0] == "dense" for f in files) and any("depths" in f.parts for f in files)
    for f in files:
        assert (tmp_path / "one" / f).read_bytes() == (tmp_path / "three" / f).read_bytes(), f
    colmap = MVSStage(MVSStage.Config(backend="colmap"))
    assert colmap.max_cpus() == 1.0 and colmap.with_threads(4).config.threads == 1


@pytest.mark.skipif(pycolmap.has_cuda, reason="pycolmap here has CUDA")
def test_colmap_backend_names_the_fix_without_cuda(tmp_path: Path, people: Scene) -> None:
    up = {"sfm": _sfm_dir(tmp_path, people)}
    with pytest.raises(ColmapUnavailableError, match="pycolmap-cuda12"):
        MVSStage(MVSStage.Config(backend="colmap")).process(CLIP, {}, _ctx(tmp_path, "mvs", up))


def test_colmap_dense_array_reader(tmp_path: Path) -> None:
    arr = np.arange(12, dtype=np.float32).reshape(3, 4)
    p = tmp_path / "x.bin"
    with open(p, "wb") as fh:
        fh.write(b"4&3&1&")
        arr.reshape(-1).tofile(fh)  # one row-major plane per channel, as COLMAP's Mat::Write does
    assert np.array_equal(read_colmap_array(p), arr)


def test_sparse_view_selection_and_depth_range(tmp_path: Path) -> None:
    opts = pycolmap.SyntheticDatasetOptions()
    opts.num_rigs, opts.num_cameras_per_rig, opts.num_frames_per_rig, opts.num_points3D = 1, 1, 5, 200
    rec = pycolmap.synthesize_dataset(opts)
    rec.write(str(tmp_path))
    names = sorted(im.name for im in rec.images.values())
    sparse = read_sparse(tmp_path, names)
    assert sparse is not None and len(sparse.xyz) == rec.num_points3D()
    by_name = {im.name: im for im in rec.images.values()}
    assert [len(v) for v in sparse.visible] == [by_name[n].num_points3D for n in names]
    cams = np.stack([by_name[n].cam_from_world().matrix() for n in names])
    src = select_sources_sparse(cams, sparse, ViewOptions(num_sources=2))
    assert all(len(s) == 2 and i not in s for i, s in enumerate(src))
    ks = np.stack([rec.cameras[by_name[n].camera_id].calibration_matrix() for n in names])
    rng = depth_ranges_sparse(cams, ks, sparse, ViewOptions(depth_percentiles=(0.0, 100.0), depth_margin=0.0))
    for i in range(len(names)):
        pts = sparse.xyz[sparse.visible[i]] @ cams[i][:, :3].T + cams[i][:, 3]
        assert rng[i] == pytest.approx([pts[:, 2].min(), pts[:, 2].max()])
    # a pair that shares no points is never chosen
    lonely = SparsePoints(sparse.xyz, [sparse.visible[0], np.zeros(0, np.int64), *sparse.visible[2:]])
    assert all(1 not in s for s in select_sources_sparse(cams, lonely, ViewOptions()))


def test_pipeline_through_the_driver(tmp_path: Path) -> None:
    """ingest -> matches -> sfm (GT poses via the reference initialiser) -> mvs -> consistency on a video."""
    import sys

    from annotate.synth.writer import synth_clip

    sys.path.insert(0, str(Path(__file__).parent))
    from test_matches import run_stages

    synth_clip(tmp_path / "synth", "static-orbit", seed=0, n_frames=12, size=(160, 120))
    ref = {"initialiser": "reference", "reference_root": str(tmp_path / "synth" / "gt"), "init": "always"}
    # poses are GT (no refinement); at 160x120 two-view poses are too coarse for the pair-consistency check
    sfm = {**ref, "intrinsics": "reference", "refine": False, "min_pair_consistency": 0.0}
    cfg = {"sfm": sfm, "mvs": FAST}
    w = tmp_path / "w"
    _, rows = run_stages(
        w, [tmp_path / "synth" / "videos" / "static-orbit.mp4"], "ingest,matches,sfm,mvs,consistency", cfg
    )
    for stage in ("sfm", "mvs", "consistency"):
        (row,) = rows[stage]
        assert row["status"] == "ok", (stage, row["reason"], row["error"])
    (cons,) = rows["consistency"]
    out = read_scene(w / cons["artifact_dir"] / "scene", load_images=False)
    gt = read_scene(tmp_path / "synth" / "gt" / "static-orbit", load_images=False)
    m = evaluate_scene(out, gt)
    # valid share at 160 x 120 with the light settings moves with the sparse points' depth ranges, so its
    # bound leaves room below the measured share
    assert m.delta125 >= 99.0 and m.valid_fraction >= 0.2
    assert cons["valid_fraction"] == pytest.approx(float(out.masks.mean()))
    # a rerun does nothing new
    _, again = run_stages(
        w, [tmp_path / "synth" / "videos" / "static-orbit.mp4"], "ingest,matches,sfm,mvs,consistency", cfg
    )
    assert [r["config_hash"] for r in again["consistency"]] == [cons["config_hash"]]
