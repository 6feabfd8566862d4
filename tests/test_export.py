"""The export stage on synthetic scenes with exact ground truth: layout round trip, an independent
vggt-omega-format reader, WebDataset shards, the COLMAP model, ranking, naming and parallel writers."""

from __future__ import annotations

import json
import multiprocessing
import uuid
from datetime import UTC, datetime
from functools import cache
from pathlib import Path

import cv2
import numpy as np
import OpenEXR
import pyarrow as pa
import pycolmap
import pytest
import webdataset as wds
from reprojection_helpers import reprojection_errors_px

from annotate.evaluation.cloud import cloud_accuracy
from annotate.synth.clip import render_preset
from classifiers.curation_features import CURATION_FEATURE_NAMES, CURATION_SCHEMA_VERSION
from manifests.schema import validate_row
from stages.base import ClipInput, ConfigError, StageContext
from stages.common.geometry import project, unproject_depth
from stages.common.layout import Scene, read_scene, write_scene
from stages.export.assemble import ExportInputError
from stages.export.fused import fuse_scene, read_fused, valid_pixels
from stages.export.layout_export import base_scene_name
from stages.export.ranking import covisibility, covisibility_ranking
from stages.export.schema import EXPORT
from stages.export.stage import Config, ExportStage

KEEP = [1, 2, 3, 4, 5]  # sfm "registered" frames 1..5 of 6: exported names are renumbered 00000..00004
K1 = -0.08  # SIMPLE_RADIAL distortion of the synthetic sfm model
F32_ATOL = 1e-5  # float32 rounding of poses (|t| < 10) and intrinsics (< 100 px) of the 96x72 clip


@cache
def gt_clip(preset: str = "static-orbit"):
    return render_preset(preset, seed=0, n_frames=6, size=(96, 72))


def _sparse_model(clip, out: Path, k1: float) -> None:
    """A COLMAP model of the GT cameras (names = ingest names, frames KEEP) whose points are unprojected
    GT depth of frame 1 and whose observations are the exact projections, distorted by ``k1``."""
    k = clip.intrinsics[0]
    rec = pycolmap.Reconstruction()
    cam = pycolmap.Camera(
        model="SIMPLE_RADIAL", width=96, height=72, params=[k[0, 0], k[0, 2] + 0.5, k[1, 2] + 0.5, k1]
    )
    cam.camera_id = 1
    rec.add_camera_with_trivial_rig(cam)
    pts = unproject_depth(k, clip.cam_from_worlds[1], clip.depths[1].astype(np.float64))[::6, ::6].reshape(-1, 3)
    pts = pts[np.isfinite(pts[:, 0])]
    obs = {}
    for i in KEEP:
        uv, z = project(clip.intrinsics[i], clip.cam_from_worlds[i], pts)
        inside = (z > 0) & np.all((uv > 0) & (uv < [95, 71]), axis=1)
        norm = (uv - k[:2, 2]) / k[0, 0]
        dist = norm * (1 + k1 * (norm**2).sum(1, keepdims=True))
        obs[i] = (np.flatnonzero(inside), dist[inside] * k[0, 0] + k[:2, 2] + 0.5)
    for i in KEEP:
        image = pycolmap.Image(name=f"{i:05d}.png", keypoints=obs[i][1], camera_id=1, image_id=i + 1)
        rec.add_image_with_trivial_frame(image, pycolmap.Rigid3d(clip.cam_from_worlds[i]))
    for p in range(len(pts)):
        track = pycolmap.Track()
        for i in KEEP:
            hit = np.flatnonzero(obs[i][0] == p)
            if hit.size:
                track.add_element(i + 1, int(hit[0]))
        if track.length() >= 2:
            rec.add_point3D(pts[p], track)
    out.mkdir(parents=True)
    rec.write_binary(str(out))


def build_upstream(root: Path, preset: str = "static-orbit", depth: bool = True, k1: float = K1) -> dict[str, Path]:
    """Artifact dirs of sfm (+ mvs + consistency when ``depth``) for the GT clip, as the stages write them."""
    clip = gt_clip(preset)
    names = [f"{i:05d}.png" for i in KEEP]
    base = dict(image_names=names, cam_from_worlds=clip.cam_from_worlds[KEEP], intrinsics=clip.intrinsics[KEEP])
    dirs = {"sfm": root / "sfm"}
    write_scene(dirs["sfm"] / "scene", Scene(**base, images=list(clip.images[KEEP]), sources=KEEP))
    _sparse_model(clip, dirs["sfm"] / "sparse", k1)
    if depth:
        dirs["mvs"], dirs["consistency"] = root / "mvs", root / "consistency"
        write_scene(dirs["mvs"] / "scene", Scene(**base, images=list(clip.images[KEEP]), depths=clip.depths[KEEP]))
        valid = clip.valid_masks[KEEP]
        zeroed = np.where(valid, clip.depths[KEEP], 0).astype(np.float32)
        write_scene(dirs["consistency"] / "scene", Scene(**base, depths=zeroed, masks=valid, sources=KEEP))
    return dirs


def export_clip(tmp: Path, upstream: dict[str, Path], source: str, export_dir: Path, **cfg):
    clip = ClipInput(clip_id=str(uuid.uuid5(uuid.NAMESPACE_URL, source)), source=source)
    art = tmp / f"art-{uuid.uuid4().hex[:6]}"
    art.mkdir()
    stage = ExportStage(Config(export_dir=str(export_dir), **cfg))
    return stage.process(clip, {}, StageContext(tmp, art, upstream))


@pytest.fixture(scope="module")
def exported(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    tmp = tmp_path_factory.mktemp("export")
    result = export_clip(tmp, build_upstream(tmp / "up"), "data/strecha_fountain_p11/images", tmp / "out")
    return tmp / "out", result.columns


def test_roundtrip_is_exact(exported: tuple[Path, dict]) -> None:
    root, cols = exported
    clip = gt_clip()
    assert cols["scene_name"] == "strecha_fountain_p11" and cols["frames_written"] == 5
    assert cols["has_depth"] and cols["has_masks"] and cols["has_sparse"] and cols["geometry_stage"] == "consistency"
    sc = read_scene(root / "scenes" / "strecha_fountain_p11")
    assert sc.image_names == [f"{i:05d}.png" for i in range(5)] and sc.sources == KEEP
    # float32 files: cameras within float32 rounding of the float64 ones, intrinsics back in our convention
    assert np.allclose(sc.cam_from_worlds, clip.cam_from_worlds[KEEP], rtol=0, atol=F32_ATOL)
    assert np.allclose(sc.intrinsics, clip.intrinsics[KEEP], rtol=0, atol=F32_ATOL)
    assert np.array_equal(np.stack(sc.images), clip.images[KEEP])
    valid = clip.valid_masks[KEEP]
    assert np.array_equal(sc.masks, valid)
    want = np.where(valid, clip.depths[KEEP], 0).astype(np.float32)
    assert sc.depths.dtype == np.float32 and np.array_equal(sc.depths.view(np.uint32), want.view(np.uint32))
    assert (root / "sequence_list.txt").read_text() == "strecha_fountain_p11\n"
    assert sc.extra["upstream_frame_names"] == [f"{i:05d}.png" for i in KEEP]
    row = {"schema_version": 1, "clip_id": "c", "stage": "export", "stage_version": 1, "config_hash": "h",
           "source": "s", "status": "ok", "started_at": datetime.now(UTC), "seconds": 0.0, "host": "h", **cols}  # fmt: skip
    validate_row(row, EXPORT)
    assert pa.Table.from_pylist([row], schema=EXPORT).num_rows == 1


def _upstream_load(root: Path, center_offset: float = 0.5) -> list[dict]:
    """A reader written from vggt-omega's documented conventions only (cv2 / numpy / json / OpenEXR): the
    scenes of ``<root>/scenes`` listed in the sequence list, z-depth EXR with 0 = invalid, masks
    (0 = invalid) zeroing depth, OpenCV camera-from-world, intrinsics with pixel centres at
    (col + ``center_offset``, row + ``center_offset``)."""
    out = []
    for name in (root / "sequence_list.txt").read_text().split():
        d = root / "scenes" / name
        names = json.loads((d / "image_names.json").read_text())
        images = np.stack([cv2.imread(str(d / "images" / n))[..., ::-1] for n in names])
        depths = []
        for n in names:
            with OpenEXR.File(str(d / "depths" / n.replace(".png", ".exr")), separate_channels=True) as f:
                depths.append(next(iter(f.channels().values())).pixels)
        masks = np.stack([cv2.imread(str(d / "masks" / n), cv2.IMREAD_GRAYSCALE) for n in names]) != 0
        out.append(dict(name=name, images=images, depths=np.where(masks, np.stack(depths), 0), masks=masks,
                        cams=np.load(d / "cam_from_worlds.npy"), ks=np.load(d / "intrinsics.npy"),
                        center=center_offset))  # fmt: skip
    return out


PAIRS = [(0, 1), (0, 2), (1, 3), (2, 4)]
MAX_MEDIAN_PX = 0.01  # acceptance bound on the GT round trip; float32 cameras alone give ~1e-5 px
MIN_WRONG_PX = 0.05  # half a pixel off moves the round trip by 0.09-0.47 px on these pairs


def _median_px(sc: dict) -> list[float]:
    out = []
    for i, j in PAIRS:
        err = reprojection_errors_px(
            sc["depths"][i], sc["ks"][i], sc["cams"][i], sc["depths"][j], sc["ks"][j], sc["cams"][j], sc["center"]
        )
        assert len(err) > 100
        out.append(float(np.median(err)))
    return out


def test_upstream_reader_reprojects_gt_depth(exported: tuple[Path, dict]) -> None:
    root, _ = exported
    clip = gt_clip()
    (sc,) = _upstream_load(root)
    assert sc["images"].shape == (5, 72, 96, 3) and np.array_equal(sc["images"], clip.images[KEEP])
    assert sc["cams"].dtype == np.float32 and sc["ks"].dtype == np.float32
    assert sc["cams"].shape == (5, 3, 4) and sc["ks"].shape == (5, 3, 3)
    assert np.all(sc["ks"][:, 0, 2] == 48.0) and np.all(sc["ks"][:, 1, 2] == 36.0)  # a centred 96x72 camera
    valid = clip.valid_masks[KEEP]
    assert np.array_equal(sc["masks"], valid) and np.all(sc["depths"][~valid] == 0)
    assert np.array_equal(sc["depths"][valid], clip.depths[KEEP][valid])
    assert max(_median_px(sc)) <= MAX_MEDIAN_PX
    (wrong,) = _upstream_load(root, center_offset=0.0)  # the same files read with integer pixel centres
    assert min(_median_px(wrong)) >= MIN_WRONG_PX


SURFACE_TOL = 0.01  # fused.ply acceptance: distance to the GT surface, share of the median GT depth
MIN_WITHIN = 0.95  # ... reached by at least this share of its points


def test_fused_cloud_lies_on_the_gt_surface(exported: tuple[Path, dict]) -> None:
    """fused.ply of the exported GT-depth scene: at least 95 % of its points within 1 % of the scene's
    median depth of the GT surface (distance along the rays of all six GT frames, the masked-out pixels
    included); a point per voxel, coloured by the frames it came from."""
    root, _ = exported
    scene_dir = root / "scenes" / "strecha_fountain_p11"
    cloud = read_fused(scene_dir / "fused.ply")
    assert json.loads((scene_dir / "export.json").read_text())["fused_points"] == len(cloud)
    pred = read_scene(scene_dir)
    n_valid = int(sum(valid_pixels(pred.depths[i], pred.masks[i]).sum() for i in range(len(pred))))
    assert 0.05 * n_valid < len(cloud) < n_valid  # downsampled, not emptied
    acc = cloud_accuracy(cloud.points, pred, gt_clip().to_scene(), tolerance=SURFACE_TOL)
    assert acc.within >= MIN_WITHIN, (acc.within, np.percentile(acc.distances / acc.scale, [50, 95]))
    # no voxel grid: one point per valid pixel, frame after frame, in the colour of its pixel
    full = fuse_scene(pred, 0.0)
    assert len(full) == n_valid
    first = valid_pixels(pred.depths[0], pred.masks[0])
    assert np.allclose(full.colors[: first.sum()], pred.images[0][first] / 255.0, atol=1e-6)
    assert cloud_accuracy(full.points, pred, gt_clip().to_scene()).within >= MIN_WITHIN
    # the same points in a world mirrored through the first camera are far off the surface
    mirrored = full.points * np.array([1.0, 1.0, -1.0])
    assert cloud_accuracy(mirrored, pred, gt_clip().to_scene()).within < 0.5


def test_scene_root_holds_scenes_only(exported: tuple[Path, dict]) -> None:
    root, _ = exported
    visible = sorted(p.name for p in root.iterdir() if not p.name.startswith("."))
    assert visible == ["metrics.jsonl", "scenes", "sequence_list.txt", "shards", "vggt_omega_dataset.yaml"]
    scenes = list((root / "scenes").iterdir())
    assert [p.name for p in scenes] == ["strecha_fountain_p11"]
    assert all((p / "image_names.json").is_file() and (p / "export.json").is_file() for p in scenes)
    import yaml

    entry = yaml.safe_load((root / "vggt_omega_dataset.yaml").read_text())["annotate"]
    assert entry == {
        "_target_": "data.datasets.unified.UnifiedDataset",
        "UNIFIED_DIR": str((root / "scenes").resolve()),
        "sequence_list_file": str((root / "sequence_list.txt").resolve()),
        "dataset_prefix": "_annotate",
        "mask_path": "masks",
        "sample_by_index": False,
        "is_synthetic": False,
    }


def test_nerfstudio_transforms(exported: tuple[Path, dict]) -> None:
    """Structure of nerfstudio's documented format (per-frame fl_x, fl_y, cx, cy, w, h, file_path,
    depth_file_path, 4x4 OpenGL camera-to-world transform_matrix) and its numbers: the nerfstudio ray
    through a pixel centre, scaled by the pixel's z-depth, reaches the same world point as our labels."""
    root, _ = exported
    d = root / "scenes" / "strecha_fountain_p11"
    meta = json.loads((d / "transforms.json").read_text())
    sc = read_scene(d)
    assert meta["camera_model"] == "OPENCV" and len(meta["frames"]) == 5
    for i, fr in enumerate(meta["frames"]):
        assert set(fr) == {"file_path", "depth_file_path", "fl_x", "fl_y", "cx", "cy", "w", "h", "transform_matrix"}
        assert (d / fr["file_path"]).is_file() and (d / fr["depth_file_path"]).is_file()
        assert (fr["w"], fr["h"]) == (96, 72) and (fr["cx"], fr["cy"]) == (48.0, 36.0)
        c2w = np.array(fr["transform_matrix"])
        assert c2w.shape == (4, 4) and np.array_equal(c2w[3], [0, 0, 0, 1])
        cv_c2w = c2w @ np.diag([1.0, -1.0, -1.0, 1.0])  # OpenGL axes back to OpenCV
        assert np.allclose(np.linalg.inv(cv_c2w)[:3], sc.cam_from_worlds[i], atol=1e-6)
        rows, cols = np.nonzero(sc.depths[i] > 0)
        z = sc.depths[i][rows, cols].astype(np.float64)
        # nerfstudio's camera rays: pixel centre (col + 0.5, row + 0.5), y up and z backward in the camera
        gl = np.stack([(cols + 0.5 - fr["cx"]) / fr["fl_x"], -(rows + 0.5 - fr["cy"]) / fr["fl_y"], -np.ones(len(z))])
        world = (c2w[:3, :3] @ (gl * z) + c2w[:3, 3:]).T
        ours = unproject_depth(sc.intrinsics[i], sc.cam_from_worlds[i], sc.depths[i].astype(np.float64))[rows, cols]
        assert np.abs(world - ours).max() < 1e-4  # float32 cameras at ~5 m


def _check_metrics_file(path: Path) -> dict[str, dict]:
    """Validate ``metrics.jsonl`` against upstream's curation schema; returns records by sequence."""
    records: dict[str, dict] = {}
    configs = set()
    for line in path.read_text().splitlines():
        rec = json.loads(line)
        assert rec["schema_version"] == CURATION_SCHEMA_VERSION == 1
        assert set(rec["feature_config"]) == {"seed", "max_points", "mask_path"}
        configs.add(json.dumps(rec["feature_config"], sort_keys=True))
        seq = rec["sequence"]
        assert isinstance(seq, str) and seq and "/" not in seq and seq not in records
        if rec["status"] == "ok":
            assert set(rec) == {"schema_version", "sequence", "status", "feature_config", "features"}
            assert list(rec["features"]) == sorted(CURATION_FEATURE_NAMES) and len(rec["features"]) == 38
            assert all(isinstance(v, float) and np.isfinite(v) for v in rec["features"].values())
        else:
            assert rec["status"] == "error" and isinstance(rec["error"], str) and "features" not in rec
        records[seq] = rec
    assert len(configs) == 1
    return records


def test_metrics_jsonl_matches_upstream_schema(exported: tuple[Path, dict]) -> None:
    root, _ = exported
    clip = gt_clip()
    (rec,) = _check_metrics_file(root / "metrics.jsonl").values()
    assert rec["sequence"] == "strecha_fountain_p11" and rec["status"] == "ok"
    assert rec["feature_config"] == {"seed": 42, "max_points": 100_000, "mask_path": "masks"}
    f = rec["features"]
    k = clip.intrinsics[0]
    assert f["Frame_Dimension_Statistics_value"] == 96.0
    assert f["Focal_Length_Statistics_value"] == pytest.approx((k[0, 0] + k[1, 1]) / (2 * 96), rel=1e-6)
    valid_share = clip.valid_masks[KEEP].mean(axis=(1, 2))
    assert f["Depth_Map_Completeness_value"] == pytest.approx(valid_share.mean(), abs=1e-12)
    assert f["Depth_Map_Completeness_Minimum_value"] == pytest.approx(valid_share.min(), abs=1e-12)
    scene_rec = json.loads((root / "scenes" / "strecha_fountain_p11" / "curation.json").read_text())
    assert scene_rec == rec


def _exr(key: str, data: bytes):
    if not key.endswith(".exr"):
        return None
    import io

    with OpenEXR.File(io.BytesIO(data), separate_channels=True) as f:
        return next(iter(f.channels().values())).pixels


def test_shards_open_with_webdataset_and_agree(exported: tuple[Path, dict]) -> None:
    root, cols = exported
    assert cols["shard_paths"] == [str(root / "shards" / "strecha_fountain_p11-000000.tar")]
    file_ks = np.load(root / "scenes" / "strecha_fountain_p11" / "intrinsics.npy")
    sc = read_scene(root / "scenes" / "strecha_fountain_p11")
    ds = wds.WebDataset(cols["shard_paths"], shardshuffle=False).decode(_exr, "rgb8")
    samples = list(ds)
    assert [s["__key__"] for s in samples] == [f"strecha_fountain_p11/{i:05d}" for i in range(5)]
    for i, s in enumerate(samples):
        assert np.array_equal(s["png"], sc.images[i])
        assert np.array_equal(s["depth.exr"].view(np.uint32), sc.depths[i].view(np.uint32))
        assert np.array_equal(s["mask.png"][..., 0] > 127, sc.masks[i])
        meta = s["json"]
        assert meta["index"] == i and meta["source"] == KEEP[i] and meta["ranking"] == sc.ranking[i].tolist()
        assert meta["pixel_center_offset"] == 0.5 and np.array_equal(np.array(meta["K"]), file_ks[i])
        assert np.array_equal(np.array(meta["cam_from_world"]), sc.cam_from_worlds[i])


def test_colmap_model_is_undistorted_pinhole(exported: tuple[Path, dict]) -> None:
    root, _ = exported
    sc = read_scene(root / "scenes" / "strecha_fountain_p11", load_images=False)
    rec = pycolmap.Reconstruction(str(root / "scenes" / "strecha_fountain_p11" / "sparse"))
    assert rec.num_cameras() == 1 and rec.num_reg_images() == 5 and rec.num_points3D() > 50
    cam = rec.cameras[1]
    k = sc.intrinsics[0]
    assert cam.model.name == "PINHOLE" and (cam.width, cam.height) == (96, 72)
    assert np.allclose(cam.params, [k[0, 0], k[1, 1], k[0, 2] + 0.5, k[1, 2] + 0.5], atol=F32_ATOL, rtol=0)
    for i, im in enumerate(sorted(rec.images.values(), key=lambda im: im.name)):
        assert im.name == sc.image_names[i]
        assert np.allclose(im.cam_from_world().matrix(), sc.cam_from_worlds[i], atol=F32_ATOL)
    # distorted observations, undistorted on export, reproject exactly under the PINHOLE cameras
    assert rec.compute_mean_reprojection_error() < 1e-4
    # ranking: row i starts with i and follows the covisibility counts of the exported model
    tracks = [[e.image_id - 1 for e in p.track.elements] for p in rec.points3D.values()]
    covis = covisibility(tracks, 5)
    assert np.array_equal(sc.ranking, covisibility_ranking(covis)) and np.array_equal(sc.ranking[:, 0], np.arange(5))
    for i in range(5):
        assert np.all(np.diff(covis[i, sc.ranking[i, 1:]]) <= 0)


def test_ranking_by_hand() -> None:
    covis = covisibility([[0, 1], [0, 1], [1, 2], [0, 2, 2], [3]], 4)
    assert covis.tolist() == [[3, 2, 1, 0], [2, 3, 1, 0], [1, 1, 2, 0], [0, 0, 0, 1]]
    assert covisibility_ranking(covis).tolist() == [[0, 1, 2, 3], [1, 0, 2, 3], [2, 1, 0, 3], [3, 2, 1, 0]]
    with pytest.raises(ValueError):
        covisibility([[0, 4]], 4)


def test_scene_names() -> None:
    assert base_scene_name("data/strecha_fountain_p11/images") == "strecha_fountain_p11"
    assert base_scene_name("data/kitti/seq_a/image_l") == "seq_a"
    assert base_scene_name("videos/My Clip (2).mp4") == "My_Clip_2"
    assert base_scene_name("videos/shards.mp4") == "shards_scene"


def test_name_collision_rerun_and_sfm_only(tmp_path: Path) -> None:
    up_full, up_sfm = build_upstream(tmp_path / "a"), build_upstream(tmp_path / "b", "static-forward", depth=False)
    out = tmp_path / "out"
    a = export_clip(tmp_path, up_full, "x/walk.mp4", out).columns
    b = export_clip(tmp_path, up_sfm, "y/walk.mp4", out, write_shards=False).columns
    assert a["scene_name"] == "walk" and b["scene_name"].startswith("walk-") and len(b["scene_name"]) == 13
    assert not b["has_depth"] and not b["has_masks"] and b["shard_paths"] == []
    assert not (out / "scenes" / b["scene_name"] / "depths").exists()
    assert (out / "scenes" / b["scene_name"] / "sparse").is_dir()
    again = export_clip(tmp_path, up_full, "x/walk.mp4", out).columns  # a rerun keeps its name, replaces files
    assert again["scene_name"] == "walk"
    assert (out / "sequence_list.txt").read_text().split() == sorted(["walk", b["scene_name"]])
    records = _check_metrics_file(out / "metrics.jsonl")
    assert records["walk"]["status"] == "ok" and records[b["scene_name"]]["status"] == "error"
    assert "no readable image or depth" in records[b["scene_name"]]["error"]  # sfm only: no depth to sample
    assert not [p for p in out.iterdir() if p.name.startswith(".staging")]


def test_shard_rollover_and_stale_shards(tmp_path: Path) -> None:
    up = build_upstream(tmp_path / "up")
    out = tmp_path / "out"
    many = export_clip(tmp_path, up, "videos/s.mp4", out, shard_max_mb=0.02, shard_depth_format="npy").columns
    assert len(many["shard_paths"]) >= 3  # ~20 kB per frame: a new shard after every frame or two
    keys = [s["__key__"] for s in wds.WebDataset(many["shard_paths"], shardshuffle=False)]
    assert keys == [f"s/{i:05d}" for i in range(5)]
    sample = next(iter(wds.WebDataset(many["shard_paths"][:1], shardshuffle=False).decode()))
    depth0 = read_scene(out / "scenes" / "s").depths[0]
    assert sample["depth.npy"].dtype == np.float32 and np.array_equal(sample["depth.npy"], depth0)
    one = export_clip(tmp_path, up, "videos/s.mp4", out).columns
    assert len(one["shard_paths"]) == 1 and sorted(p.name for p in (out / "shards").iterdir()) == ["s-000000.tar"]


def test_jpg_export_reads_back_through_the_trainer(tmp_path: Path) -> None:
    from annotate.trainer.data import SceneSource

    up = build_upstream(tmp_path / "up")
    cols = export_clip(tmp_path, up, "videos/j.mp4", tmp_path / "out", image_format="jpg").columns
    assert sorted(p.name for p in (tmp_path / "out" / "scenes" / "j" / "images").iterdir())[0] == "00000.jpg"
    keys = set(next(iter(wds.WebDataset(cols["shard_paths"], shardshuffle=False))))
    assert {"jpg", "depth.exr", "mask.png", "json"} <= keys and "png" not in keys
    a, b = SceneSource(tmp_path / "out", "layout").load("j"), SceneSource(tmp_path / "out", "shards").load("j")
    assert np.array_equal(a["images"], b["images"]) and np.array_equal(a["depths"], b["depths"])
    err = np.abs(a["images"].astype(int) - gt_clip().images[KEEP]).mean()
    assert err < 4.0  # JPEG quality 95 on 96x72 synthetic textures


def test_bad_input_and_config(tmp_path: Path) -> None:
    with pytest.raises(ExportInputError):
        export_clip(tmp_path, {"sfm": tmp_path / "nothing"}, "videos/x.mp4", tmp_path / "out")
    with pytest.raises(ConfigError):
        Config.from_dict({"export_root": "x"})
    with pytest.raises(ValueError):
        Config(shard_max_mb=0)
    rejected = export_clip(
        tmp_path, build_upstream(tmp_path / "up", depth=False), "videos/x.mp4", tmp_path / "o", min_frames=6
    )
    assert rejected.status == "rejected" and "5 frame(s)" in rejected.reason


def _worker(args: tuple[str, str, str]) -> str:
    tmp, up_root, source = args
    up = {"sfm": Path(up_root) / "sfm"}
    return export_clip(Path(tmp), up, source, Path(tmp) / "out", write_sparse=False).columns["scene_name"]


def test_parallel_exports_keep_the_sequence_list_consistent(tmp_path: Path) -> None:
    build_upstream(tmp_path / "up", depth=False)
    jobs = [(str(tmp_path), str(tmp_path / "up"), f"/v{i % 3}/clip{i // 3}.mp4") for i in range(6)]
    with multiprocessing.get_context("fork").Pool(2) as pool:
        names = pool.map(_worker, jobs)
    assert len(set(names)) == 6  # clip0 x3 and clip1 x3: one plain name and two suffixed ones each
    listed = (tmp_path / "out" / "sequence_list.txt").read_text().split()
    assert listed == sorted(names)
    assert len(list((tmp_path / "out" / "shards").glob("*.tar"))) == 6


@pytest.mark.slow
def test_whole_pipeline_exports_and_reruns_nothing(tmp_path: Path) -> None:
    """ingest -> ... -> sfm -> export (hard requirements only) through the runner, on the real stages."""
    from annotate.inputs import parse_list
    from annotate.pipeline import configured_pipeline, load_run_config, make_executor, select
    from annotate.runner.driver import Driver

    clip = render_preset("static-orbit", seed=0, n_frames=16, size=(256, 192))
    folder = tmp_path / "orbit_scene" / "images"
    folder.mkdir(parents=True)
    for i, im in enumerate(clip.images):
        cv2.imwrite(str(folder / f"{i:05d}.png"), im[..., ::-1])
    out = tmp_path / "exp"
    pipe = configured_pipeline(load_run_config(None, [f"export.export_dir={json.dumps(str(out))}"]))
    if "sfm" not in pipe:
        pytest.skip("the sfm stage is not registered")

    needed, stack = [], ["export"]  # export and its hard requirements only: optional stages stay out of it
    while stack:
        name = stack.pop()
        if name not in needed:
            needed.append(name)
            stack.extend(type(pipe[name]).requires)
    selected = select(",".join(needed), pipe)

    def run() -> dict:
        ex = make_executor("local", 0)
        try:
            return Driver(pipe, selected, tmp_path / "w", ex, progress=False).run(parse_list(folder)).as_dict()
        finally:
            ex.close()

    first = run()
    assert first["stages"]["export"] == {"ok": 1}, first
    assert json.loads((out / "scenes" / "orbit_scene" / "export.json").read_text())["geometry_stage"] == "sfm"
    sc = read_scene(out / "scenes" / "orbit_scene")
    assert len(sc) == 16 and sc.ranking.shape == (16, 16) and (out / "sequence_list.txt").read_text() == "orbit_scene\n"
    rec = pycolmap.Reconstruction(str(out / "scenes" / "orbit_scene" / "sparse"))
    assert rec.num_reg_images() == 16 and rec.cameras[1].model.name == "PINHOLE"
    assert rec.compute_mean_reprojection_error() < 1.0
    assert np.allclose(rec.cameras[1].params[2:], sc.intrinsics[0, :2, 2] + 0.5, atol=1e-4)  # float32 file
    assert run()["tasks_run"] == 0

    # settings under which sfm rejects the clip: its exported scene and shards are withdrawn
    strict = configured_pipeline(
        load_run_config(None, [f"export.export_dir={json.dumps(str(out))}", "sfm.min_registered_ratio=1.01"])
    )
    ex = make_executor("local", 0)
    try:
        Driver(strict, select(",".join(needed), strict), tmp_path / "w", ex, progress=False).run(parse_list(folder))
    finally:
        ex.close()
    assert not (out / "scenes" / "orbit_scene").exists() and (out / "sequence_list.txt").read_text() == ""
    assert not list((out / "shards").glob("orbit_scene-*.tar"))
    # back to the first settings: sfm's rows are current again, export's scene is gone, so export reruns alone
    back = run()
    assert back["tasks_run"] == 1 and back["stages"]["export"] == {"ok": 1}, back
    assert (
        len(read_scene(out / "scenes" / "orbit_scene")) == 16
        and (out / "sequence_list.txt").read_text() == "orbit_scene\n"
    )


def test_cli_export_dir_becomes_the_stage_config(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    from annotate.commands import run as run_cmd
    from annotate.pipeline import configured_pipeline

    parser = argparse.ArgumentParser()
    run_cmd.add_parser(parser.add_subparsers())
    seen = {}

    class Stop(Exception):
        pass

    def capture(config):
        seen["config"] = config
        raise Stop

    monkeypatch.setattr(run_cmd, "configured_pipeline", capture)
    args = parser.parse_args(["run", "v.txt", "-w", str(tmp_path / "w"), "--export-dir", str(tmp_path / "123")])
    with pytest.raises(Stop):
        args.func(args)
    want = str((tmp_path / "123").resolve())
    assert seen["config"].stages["export"] == {"export_dir": want}
    assert configured_pipeline(seen["config"])["export"].config.export_dir == want
    args = parser.parse_args(["run", "v.txt"])  # no option: the stage default (<workdir>/export), same config hash
    with pytest.raises(Stop):
        args.func(args)
    assert "export" not in seen["config"].stages
    assert ExportStage().export_root(tmp_path) == (tmp_path / "export").resolve()
