"""The ingest stage through the runner: real shared videos and folders, and every kind of bad input
giving its own row while the run goes on."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from runner_helpers import make_image_folder, write_list, write_video

from annotate.inputs import parse_list
from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select
from annotate.runner.driver import Driver
from manifests.parquet_io import read_latest

# case -> (path under shared data, kind, source frames, source (w, h))
CASES = {
    "bikes": ("video_shot_cuts_bikes/bikes.mp4", "video", 250, (640, 272)),
    "bunny": ("video_animation_big_buck_bunny/bigbuckbunny.mp4", "video", 132, (1280, 720)),
    "terminal": ("video_screen_recording_terminal/tutorial.mp4", "video", 164, (1200, 600)),
    "people": ("video_static_camera_people/one-by-one-person-detection.mp4", "video", 1394, (768, 432)),
    "lady": ("video_dynamic_lady_running/lady-running.mp4", "video", 65, (854, 480)),
    "strecha": ("strecha_fountain_p11/images", "images", 11, (768, 512)),
    "temple": ("middlebury_mvs_temple_sparse_ring/images", "images", 16, (640, 480)),
    "kitti": ("kitti_odometry_seq_a/image_l", "images", 51, (1226, 370)),
    "icl": ("icl_nuim_livingroom1_clean_open3d/image", "images", 100, (640, 480)),
    "fox": ("instant_ngp_fox/images", "images", 50, (1080, 1920)),
    "motorcycle": ("middlebury2014_motorcycle_stereo/images", "images", 2, (741, 500)),
    "sacre": ("multiview_sacre_coeur_hloc/mapping", "images", 10, None),
}


def run_ingest(workdir: Path, list_file: Path, config=None):
    pipeline = configured_pipeline(RunConfig(stages={"ingest": config or {}}))
    executor = make_executor("local", 0)
    summary = Driver(pipeline, select("ingest", pipeline), workdir, executor).run(parse_list(list_file))
    rows = {
        r["source"]: r for r in read_latest(workdir, "ingest").to_pylist() if "duplicate" not in (r["reason"] or "")
    }
    return summary, rows


@pytest.mark.slow
def test_every_shared_case_ingests_with_its_frame_count_and_size(shared_data, tmp_path):
    paths = {k: shared_data / v[0] for k, v in CASES.items()}
    _, rows = run_ingest(tmp_path / "w", write_list(tmp_path / "l.txt", list(paths.values())))
    for key, (_, kind, n_src, size) in CASES.items():
        row = rows[str(paths[key].resolve())]
        assert row["status"] == "ok", (key, row["error"])
        assert row["source_kind"] == kind and row["n_source_frames"] == n_src, key
        if size:
            assert (row["source_width"], row["source_height"]) == size, key
            assert max(row["width"], row["height"]) == min(640, max(size)), key
            assert row["scale"] == pytest.approx(row["width"] / size[0], abs=1e-9)
        assert len(row["content_hash"]) == 64
        frames = json.loads((tmp_path / "w" / row["artifact_dir"] / "frames.json").read_text())
        assert (
            len(frames) == row["n_frames"] == len(list((tmp_path / "w" / row["artifact_dir"] / "frames").glob("*.png")))
        )
        if kind == "video":
            fps = row["fps"]
            expected = min(64, max(round(n_src / fps * 6.0), min(24, n_src)))
            assert abs(row["n_frames"] - expected) <= 1, (key, row["n_frames"], expected)
            assert all(isinstance(f["source"], int) for f in frames) and frames[0]["source"] == 0
        else:
            assert row["n_frames"] == min(64, n_src)
            assert [f["source"] for f in frames] == sorted(f["source"] for f in frames) or key == "kitti"
    assert rows[str(paths["sacre"].resolve())]["uniform_size"] is False
    assert rows[str(paths["kitti"].resolve())]["uniform_size"] is True


def test_bad_inputs_each_give_a_row_and_the_run_goes_on(shared_data, tmp_path):
    d = tmp_path / "in"
    d.mkdir()
    make_image_folder(d / "good", n=3)
    (d / "empty.mp4").write_bytes(b"")
    (d / "notes.mp4").write_text("this is not a video\n" * 50)
    bikes = (shared_data / "video_shot_cuts_bikes/bikes.mp4").read_bytes()
    (d / "truncated.mp4").write_bytes(bikes[: len(bikes) * 2 // 5])
    rng = np.random.default_rng(0)
    write_video(d / "one_frame.mp4", [rng.integers(0, 255, (48, 64, 3), dtype=np.uint8)])
    make_image_folder(d / "single", n=1)
    bad_folder = make_image_folder(d / "has_corrupt", n=3)
    (bad_folder / "frame001.png").write_bytes(b"\x89PNG\r\n\x1a\n garbage")
    (d / "empty_dir").mkdir()
    (d / "doc.txt").write_text("x")
    lst = write_list(
        tmp_path / "videos.txt",
        [
            "in/good",
            "in/missing.mp4",
            "in/empty.mp4",
            "in/notes.mp4",
            "in/truncated.mp4",
            "in/one_frame.mp4",
            "in/single",
            "in/has_corrupt",
            "in/empty_dir",
            "in/doc.txt",
            "  in/good  ",
            "# a comment line",
        ],
    )
    summary, rows = run_ingest(tmp_path / "w", lst)
    assert summary.tasks_run == 11

    def row(name):
        return rows[str((d / name).resolve())] if name != "dup" else None

    assert row("good")["status"] == "ok" and row("good")["n_frames"] == 3
    expect_failed = {
        "missing.mp4": "MediaNotFound",
        "empty.mp4": "EmptyMedia",
        "notes.mp4": ("UnsupportedMedia", "CorruptMedia"),
        "truncated.mp4": "CorruptMedia",
        "has_corrupt": "CorruptMedia",
        "empty_dir": "EmptyMedia",
        "doc.txt": "UnsupportedMedia",
    }
    codes = {
        "MediaNotFound": "ingest.media_not_found",
        "EmptyMedia": "ingest.empty_media",
        "CorruptMedia": "ingest.corrupt_media",
        "UnsupportedMedia": "ingest.unsupported_media",
    }
    for name, err in expect_failed.items():
        r = row(name)
        assert r["status"] == "failed", (name, r)
        assert r["error_type"] in (err if isinstance(err, tuple) else (err,)), (name, r["error_type"], r["error"])
        assert r["error"] and "\n" not in r["error"]
        assert r["reason_code"] == codes[r["error_type"]], (name, r["reason_code"])
    for name in ("one_frame.mp4", "single"):
        assert row(name)["status"] == "rejected" and "at least 2" in row(name)["reason"], name
        assert row(name)["reason_code"] == "ingest.too_few_frames", name
    # the duplicate line: its own rejected row, naming the first line
    dups = [r for r in read_latest(tmp_path / "w", "ingest").to_pylist() if r["reason"] and "duplicate" in r["reason"]]
    assert len(dups) == 1 and "line 3" in dups[0]["reason"] and dups[0]["reason_code"] == "ingest.duplicate"
    every = read_latest(tmp_path / "w", "ingest").to_pylist()
    assert all(r["reason_code"] for r in every if r["status"] != "ok") and len(every) == 11
    assert "corrupt" in row("has_corrupt")["error"].lower() or "frame001" in row("has_corrupt")["error"]


def test_sampling_options_and_relative_paths(shared_data, tmp_path):
    shutil.copy(shared_data / "video_shot_cuts_bikes/bikes.mp4", tmp_path / "bikes.mp4")
    lst = write_list(tmp_path / "v.txt", ["bikes.mp4"])
    _, rows = run_ingest(tmp_path / "w", lst, {"target_fps": 2.0, "max_side": 320, "dense_min_frames": 0})
    r = rows[str((tmp_path / "bikes.mp4").resolve())]
    assert r["n_frames"] == 20 and (r["width"], r["height"]) == (320, 136)
    frames = json.loads((tmp_path / "w" / r["artifact_dir"] / "frames.json").read_text())
    steps = np.diff([f["source"] for f in frames])
    assert set(steps.tolist()) <= {12, 13}  # 25 fps -> 2 fps
    _, rows = run_ingest(tmp_path / "w2", lst, {"target_fps": None, "stride": 5, "max_frames": 30})
    frames = json.loads(
        (tmp_path / "w2" / rows[str((tmp_path / "bikes.mp4").resolve())]["artifact_dir"] / "frames.json").read_text()
    )
    assert len(frames) == 30 and frames[0]["source"] == 0 and frames[-1]["source"] == 245


def test_a_calibration_that_comes_with_the_input_is_scaled_into_frames_json(shared_data, tmp_path):
    """KITTI's calib.txt beside ``image_l`` (fx = 707.0912, cx = 601.8873, cy = 183.1104 at 1226 x 370), a JSON
    sidecar beside a video, and a malformed sidecar: the first two reach frames.json at the written size
    (c' = (c + 0.5) s - 0.5, f' = f s), the last is a failed row naming the file, and a folder without
    either has no intrinsics."""
    from stages.common.geometry import scale_intrinsics

    video = write_video(tmp_path / "clip.mp4", [np.full((48, 64, 3), 40 * i, np.uint8) for i in range(4)])
    (tmp_path / "clip.mp4.intrinsics.json").write_text(
        json.dumps({"fx": 100.0, "fy": 101.0, "cx": 63.5, "cy": 47.5, "width": 128, "height": 96})
    )
    bad = make_image_folder(tmp_path / "bad", 3)
    (bad / "intrinsics.json").write_text('{"fx": 100}')
    plain = make_image_folder(tmp_path / "plain", 3)
    kitti = shared_data / "kitti_odometry_seq_a" / "image_l"
    _, rows = run_ingest(tmp_path / "w", write_list(tmp_path / "l.txt", [kitti, video, bad, plain]))

    def frames(src: Path) -> list[dict]:
        return json.loads((tmp_path / "w" / rows[str(src.resolve())]["artifact_dir"] / "frames.json").read_text())

    row = rows[str(kitti.resolve())]
    assert row["status"] == "ok" and row["calibration"] == str((kitti.parent / "calib.txt").resolve())
    k_src = np.array([[707.0912, 0, 601.8873], [0, 707.0912, 183.1104], [0, 0, 1]])
    f0 = frames(kitti)[0]
    expected = scale_intrinsics(k_src, f0["width"] / 1226, f0["height"] / 370)
    np.testing.assert_allclose(f0["intrinsics"], expected, rtol=1e-9)
    assert f0["intrinsics"][0][0] == pytest.approx(707.0912 * 640 / 1226, rel=2e-3)

    v0 = frames(video)[0]
    np.testing.assert_allclose(v0["intrinsics"], [[50.0, 0, 31.5], [0, 50.5, 23.5], [0, 0, 1]], rtol=1e-9)
    assert rows[str(bad.resolve())]["status"] == "failed"
    assert "CalibrationError" in rows[str(bad.resolve())]["error_type"]
    assert "intrinsics.json" in rows[str(bad.resolve())]["error"]
    assert rows[str(plain.resolve())]["calibration"] is None and "intrinsics" not in frames(plain)[0]


def test_a_calibration_for_another_aspect_ratio_is_refused(tmp_path):
    from stages.ingest.calibration import CalibrationError, find_calibration

    folder = make_image_folder(tmp_path / "f", 2)
    (folder / "intrinsics.json").write_text(
        json.dumps({"fx": 1, "fy": 1, "cx": 0, "cy": 0, "width": 100, "height": 100})
    )
    cal = find_calibration(folder)
    assert cal is not None and cal.size == (100, 100)
    with pytest.raises(CalibrationError, match="aspect"):
        cal.for_frame((64, 48), (64, 48))
    np.testing.assert_allclose(cal.for_frame((200, 200), (50, 50))[0], [0.5, 0, -0.25])  # from its 100 x 100


#: Middlebury 2014 "Motorcycle" calib.txt, full resolution (the shared case is this pair down-sampled x4)
MIDDLEBURY_CALIB = """cam0=[3979.911 0 1244.772; 0 3979.911 1019.507; 0 0 1]
cam1=[3979.911 0 1369.115; 0 3979.911 1019.507; 0 0 1]
doffs=124.343
baseline=193.001
width=2964
height=1988
ndisp=270
isint=0
vmin=23
vmax=245
dyavg=0
dymax=0
"""


def test_middlebury_calib_parses_both_cameras_and_refuses_malformed_ones():
    from stages.common.calib_files import format_middlebury_calib, is_middlebury_calib, parse_middlebury_calib

    c = parse_middlebury_calib(MIDDLEBURY_CALIB)
    assert is_middlebury_calib(MIDDLEBURY_CALIB) and not is_middlebury_calib("P0: 1 0 0 0 0 1 0 0 0 0 1 0\n")
    assert c.cam0[0, 0] == 3979.911 and c.cam0[1, 2] == 1019.507
    assert c.cam1[0, 2] - c.cam0[0, 2] == pytest.approx(c.doffs, abs=1e-9)
    assert c.baseline_mm == 193.001 and c.size == (2964, 1988)
    with pytest.raises(ValueError, match="cam1"):
        parse_middlebury_calib("cam0=[1 0 1; 0 1 1; 0 0 1]\n")
    back = parse_middlebury_calib(format_middlebury_calib(c))  # the writer the tests and benchmarks use
    np.testing.assert_array_equal(np.stack([back.cam0, back.cam1]), np.stack([c.cam0, c.cam1]))
    assert (back.doffs, back.baseline_mm, back.size) == (c.doffs, c.baseline_mm, c.size)
    with pytest.raises(ValueError, match="9 numbers"):
        parse_middlebury_calib(
            MIDDLEBURY_CALIB.replace("0 3979.911 1019.507; 0 0 1]\ncam1", "0 3979.911; 0 0 1]\ncam1")
        )


def test_a_middlebury_folder_gets_each_image_its_own_k(tmp_path):
    """im0 / im1 with Middlebury's calib.txt inside the folder: each frame gets its camera's K, scaled to the
    written size; an image that is neither im0* nor im1* fails the clip; a calib.txt in another format is
    not a calibration."""
    pair = tmp_path / "pair"
    make_image_folder(pair, 2, size=(2964 // 8, 1988 // 8))
    for i, name in enumerate(("im0.png", "im1.png")):
        (pair / f"frame{i:03d}.png").rename(pair / name)
    (pair / "calib.txt").write_text(MIDDLEBURY_CALIB)
    odd = make_image_folder(tmp_path / "odd", 2, size=(2964 // 8, 1988 // 8))
    (odd / "calib.txt").write_text(MIDDLEBURY_CALIB)
    other = make_image_folder(tmp_path / "other", 2)
    (other / "calib.txt").write_text("focal 500\n")
    _, rows = run_ingest(tmp_path / "w", write_list(tmp_path / "l.txt", [pair, odd, other]))

    row = rows[str(pair.resolve())]
    assert row["status"] == "ok" and row["calibration"] == str((pair / "calib.txt").resolve())
    frames = json.loads((tmp_path / "w" / row["artifact_dir"] / "frames.json").read_text())
    assert [f["source"] for f in frames] == ["im0.png", "im1.png"]
    s = frames[0]["width"] / 2964
    k0, k1 = (np.asarray(f["intrinsics"]) for f in frames)
    assert k0[0, 0] == pytest.approx(3979.911 * s, rel=1e-3)
    assert k1[0, 2] - k0[0, 2] == pytest.approx(124.343 * s, rel=1e-3)
    assert rows[str(odd.resolve())]["status"] == "failed" and "no camera for" in rows[str(odd.resolve())]["error"]
    assert rows[str(other.resolve())]["status"] == "ok" and rows[str(other.resolve())]["calibration"] is None


def test_an_intrinsics_json_may_give_each_image_its_own_k(tmp_path):
    """``{"images": {name: K}}``: every image its own K (a stereo pair whose cameras differ in cx); an image
    the file does not name fails the clip rather than getting another image's K."""
    pair = make_image_folder(tmp_path / "pair", 2)
    ks = {"frame000.png": (100.0, 32.0), "frame001.png": (100.0, 20.0)}
    spec = {
        "images": {n: {"fx": f, "fy": f, "cx": cx, "cy": 23.5} for n, (f, cx) in ks.items()},
        "width": 64,
        "height": 48,
    }
    (pair / "intrinsics.json").write_text(json.dumps(spec))
    short = make_image_folder(tmp_path / "short", 2)
    (short / "intrinsics.json").write_text(
        json.dumps({**spec, "images": {"frame000.png": spec["images"]["frame000.png"]}})
    )
    _, rows = run_ingest(tmp_path / "w", write_list(tmp_path / "l.txt", [pair, short]))
    row = rows[str(pair.resolve())]
    assert row["status"] == "ok"
    frames = json.loads((tmp_path / "w" / row["artifact_dir"] / "frames.json").read_text())
    assert [f["intrinsics"][0][2] for f in frames] == [32.0, 20.0]
    bad = rows[str(short.resolve())]
    assert bad["status"] == "failed" and "no camera for 'frame001.png'" in bad["error"]
