"""``annotate view --save``: the Rerun recording of a real run, read back with Rerun's own reader."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from annotate.cli import main
from manifests.parquet_io import read_latest


def _entities(path: Path) -> dict[str, dict[str, object]]:
    """{entity path: {component column: its first row's value}} of an .rrd file, through rerun's RrdReader."""
    import rerun as rr

    out: dict[str, dict[str, object]] = defaultdict(dict)
    for chunk in rr.chunk.RrdReader(path).stream():
        batch = chunk.to_record_batch()
        for name in batch.schema.names:
            if ":" in name and batch.num_rows:
                out[chunk.entity_path][name] = batch.column(name)[0].as_py()
    return out


@pytest.mark.slow
def test_saved_recording_holds_every_clip(tiny_run, tmp_path, capsys):
    workdir, _ = tiny_run
    rrd = tmp_path / "run.rrd"
    assert main(["view", str(workdir), "--save", str(rrd)]) == 0
    assert "2 clip(s), 1 accepted" in capsys.readouterr().out
    ents = _entities(rrd)
    (export,) = read_latest(workdir, "export").to_pylist()
    scene = Path(export["export_path"])
    root = "/clips/static-orbit"
    cams = sorted(
        e for e, c in ents.items() if e.startswith(f"{root}/world/cameras/") and "Pinhole:image_from_camera" in c
    )
    assert len(cams) == export["frames_written"] == 12
    ks, poses = np.load(scene / "intrinsics.npy"), np.load(scene / "cam_from_worlds.npy")
    for i, cam in enumerate(cams):
        # rerun's intrinsics are column-major with pixel centres at +0.5, as the exported intrinsics.npy
        assert np.allclose(np.reshape(ents[cam]["Pinhole:image_from_camera"][0], (3, 3)).T, ks[i], atol=1e-4)
        assert np.allclose(ents[cam]["Transform3D:translation"][0], poses[i][:, 3], atol=1e-5)
        assert ents[cam]["Pinhole:resolution"][0] == [192.0, 144.0]
        for child, column in (
            ("image", "EncodedImage:blob"),
            ("depth", "DepthImage:buffer"),
            ("valid", "SegmentationImage:buffer"),
        ):
            assert column in ents[f"{cam}/{child}"], (cam, child)
    fused = ents[f"{root}/world/fused"]["Points3D:positions"]
    assert len(fused) == json.loads((scene / "export.json").read_text())["fused_points"] > 1000
    assert len(ents[f"{root}/world/sparse"]["Points3D:positions"]) > 100
    assert "**accepted**" in ents[f"{root}/status"]["TextDocument:text"][0]
    # the clip sfm rejected: the cameras and points of the frames it registered, and why it stopped
    (rejected,) = [r for r in read_latest(workdir, "sfm").to_pylist() if r["status"] == "rejected"]
    registered = len(json.loads((workdir / rejected["artifact_dir"] / "scene" / "image_names.json").read_text()))
    status = ents["/clips/textureless/status"]["TextDocument:text"][0]
    assert "stopped at sfm" in status and rejected["reason"].split(":")[0] in status
    cams = [
        e for e, c in ents.items() if e.startswith("/clips/textureless/world/cameras/") and "Pinhole:resolution" in c
    ]
    assert len(cams) == registered > 0 and "/clips/textureless/world/fused" not in ents
    assert not any(e.endswith("/depth") for e in ents if e.startswith("/clips/textureless/"))
    # one clip by name
    one = tmp_path / "one.rrd"
    assert main(["view", "-w", str(workdir), "textureless", "--save", str(one)]) == 0
    assert not any(e.startswith("/clips/static-orbit") for e in _entities(one))


def test_view_without_a_display_asks_for_save(tmp_path, monkeypatch, caplog):
    (tmp_path / "manifests").mkdir()
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert main(["view", str(tmp_path)]) == 2
    assert "--save" in caplog.text
    assert main(["view", str(tmp_path / "nowhere"), "--save", str(tmp_path / "x.rrd")]) == 2
    assert "not an annotate workdir" in caplog.text
