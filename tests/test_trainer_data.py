"""The trainer's data source yields the same arrays from the unified layout and from the shards."""

from __future__ import annotations

import random
from pathlib import Path

import numpy as np
import pytest
from reprojection_helpers import reprojection_errors_px
from test_export import F32_ATOL, KEEP, build_upstream, export_clip, gt_clip

from annotate.trainer.data import (
    LayoutSource,
    SceneSource,
    ShardSource,
    TrainerDataError,
    sample_views,
    select_views,
    torch_dataset,
)

ARRAY_KEYS = ("images", "depths", "masks", "cam_from_worlds", "intrinsics", "ranking")


@pytest.fixture(scope="module")
def root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    tmp = tmp_path_factory.mktemp("trainer")
    out = tmp / "export"
    export_clip(tmp, build_upstream(tmp / "a"), "d/orbit.mp4", out)
    export_clip(tmp, build_upstream(tmp / "b", "static-forward", depth=False), "d/forward/frames", out)
    export_clip(tmp, build_upstream(tmp / "c"), "d/npy.mp4", out, shard_depth_format="npy", shard_max_mb=0.03)
    return out


def _assert_same(a: dict, b: dict) -> None:
    assert a["scene"] == b["scene"] and a["names"] == b["names"] and a["sources"] == b["sources"]
    for key in ARRAY_KEYS:
        if a[key] is None or b[key] is None:
            assert a[key] is None and b[key] is None, key
            continue
        assert a[key].dtype == b[key].dtype and np.array_equal(a[key], b[key]), key


def test_layout_and_shards_yield_identical_scenes(root: Path) -> None:
    layout, shards = SceneSource(root, "layout"), SceneSource(root, "shards")
    assert layout.scene_names() == shards.scene_names() == ["forward", "npy", "orbit"]
    n = 0
    for a, b in zip(layout.scenes(), shards.scenes(), strict=True):
        _assert_same(a, b)
        n += 1
    assert n == 3
    orbit = layout.load("orbit")
    clip = gt_clip()
    assert orbit["images"].shape == (5, 72, 96, 3) and orbit["images"].dtype == np.uint8
    assert orbit["depths"].shape == (5, 72, 96) and orbit["depths"].dtype == np.float32
    assert orbit["masks"].dtype == bool and np.array_equal(orbit["masks"], clip.valid_masks[KEEP])
    assert np.allclose(orbit["cam_from_worlds"], clip.cam_from_worlds[KEEP], rtol=0, atol=F32_ATOL)
    assert np.allclose(orbit["intrinsics"], clip.intrinsics[KEEP], rtol=0, atol=F32_ATOL)
    assert orbit["ranking"].shape == (5, 5)
    forward = shards.load("forward")
    assert forward["depths"] is None and forward["masks"] is None and forward["sources"] == KEEP


def test_allowlist_restricts_both_formats(root: Path, tmp_path: Path) -> None:
    assert SceneSource(root).format == "layout"
    list_file = root / "sequence_list.txt"
    saved = list_file.read_text()
    try:
        list_file.write_text("orbit\n")
        assert LayoutSource(root).scene_names() == ShardSource(root).scene_names() == ["orbit"]
    finally:
        list_file.write_text(saved)
    with pytest.raises(TrainerDataError):
        SceneSource(tmp_path)


def test_view_sampling_and_torch_dataset(root: Path) -> None:
    rng = random.Random(0)
    for _ in range(50):
        idx = sample_views(20, 4, rng, window=6)
        assert len(idx) == 4 and len(set(idx)) == 4 and idx[-1] - idx[0] < 6
    assert sample_views(3, 8, rng) == [0, 1, 2]
    src = SceneSource(root, "shards")
    full = src.load("orbit")
    sub = select_views(full, [1, 3])
    assert np.array_equal(sub["depths"], full["depths"][[1, 3]]) and sub["names"] == ["00001.png", "00003.png"]

    import torch.utils.data as tud

    ds = torch_dataset(src, n_views=3, window=4, seed=1)
    items = list(tud.DataLoader(ds, batch_size=None, num_workers=0))
    assert [it["scene"] for it in items] == ["forward", "npy", "orbit"] and len(ds) == 3
    for it in items:
        ref = src.load(it["scene"])
        idx = [ref["names"].index(n) for n in it["names"]]
        assert len(idx) == 3 and idx[-1] - idx[0] < 4
        assert np.array_equal(np.asarray(it["cam_from_worlds"]), ref["cam_from_worlds"][idx])
        assert np.array_equal(np.asarray(it["images"]), ref["images"][idx])


def test_data_source_reprojects_gt_depth_exactly(root: Path) -> None:
    """The data source's cameras (pixel centres at integers) and depth of a GT-exported scene agree."""
    orbit = SceneSource(root, "layout").load("orbit")
    d, ks, cams = orbit["depths"], orbit["intrinsics"], orbit["cam_from_worlds"]
    for i, j in [(0, 1), (1, 3), (2, 4)]:
        err = reprojection_errors_px(d[i], ks[i], cams[i], d[j], ks[j], cams[j], center=0.0)
        assert len(err) > 100 and np.median(err) < 5e-4  # 0.000 px at 3 decimals; float32 cameras


def _make_legacy_root(new_root: Path, old: Path) -> None:
    """An export root as older annotate wrote it: scenes beside shards/ under the root, float64 cameras,
    intrinsics with pixel centres at integers, meta.json without ``pixel_center_offset``, shard K the same."""
    import io
    import json
    import shutil
    import tarfile

    old.mkdir()
    shutil.copy(new_root / "sequence_list.txt", old / "sequence_list.txt")
    for scene in (new_root / "scenes").iterdir():
        shutil.copytree(scene, old / scene.name)
        ks = np.load(scene / "intrinsics.npy").astype(np.float64)
        ks[:, :2, 2] -= 0.5
        np.save(old / scene.name / "intrinsics.npy", ks)
        np.save(old / scene.name / "cam_from_worlds.npy", np.load(scene / "cam_from_worlds.npy").astype(np.float64))
        meta = json.loads((scene / "meta.json").read_text())
        del meta["pixel_center_offset"]
        (old / scene.name / "meta.json").write_text(json.dumps(meta))
    (old / "shards").mkdir()
    for shard in (new_root / "shards").iterdir():
        with tarfile.open(shard) as src, tarfile.open(old / "shards" / shard.name, "w") as dst:
            for member in src.getmembers():
                data = src.extractfile(member).read()
                if member.name.endswith(".json"):
                    m = json.loads(data)
                    m["K"] = (np.array(m.pop("K")) - np.array([[0, 0, 0.5], [0, 0, 0.5], [0, 0, 0]])).tolist()
                    del m["pixel_center_offset"]
                    data = json.dumps(m).encode()
                member.size = len(data)
                dst.addfile(member, io.BytesIO(data))


def test_older_export_roots_still_read(root: Path, tmp_path: Path) -> None:
    old = tmp_path / "old"
    _make_legacy_root(root, old)
    for fmt in ("layout", "shards"):
        new_src, old_src = SceneSource(root, fmt), SceneSource(old, fmt)
        assert old_src.scene_names() == new_src.scene_names()
        for name in new_src.scene_names():
            a, b = new_src.load(name), old_src.load(name)
            assert np.allclose(a["intrinsics"], b["intrinsics"], rtol=0, atol=1e-12), (fmt, name)
            assert np.array_equal(a["cam_from_worlds"], b["cam_from_worlds"])
    # exporting a clip into the old root moves its scene into scenes/ and keeps the other scenes readable
    out = export_clip(tmp_path, build_upstream(tmp_path / "up"), "d/orbit.mp4", old).columns
    assert out["export_path"] == str(old / "scenes" / "orbit") and not (old / "orbit").exists()
    assert (old / "npy").is_dir() and (old / "sequence_list.txt").read_text() == "orbit\n"
