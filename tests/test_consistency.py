"""Consistency check on hand-made depth maps with exact expected valid counts, and the stage itself.

Three cameras on the x axis (centres 0, B, 2B, same rotation) see a fronto-parallel plane at z = 2 with
fx = 100 and B = 0.04: the disparity between neighbours is exactly 2 pixels, so every pixel of frame 0
lands on pixel u - 2 of frame 1 and u - 4 of frame 2. Frame 0 holds a planted 3 x 3 block at z = 2.5.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from manifests.schema import get_schema
from stages.base import ClipInput, StageContext, Status
from stages.common.layout import Scene, read_scene, write_scene
from stages.consistency.check import ConsistencyOptions, agreement, consistency_masks, neighbours_by_distance
from stages.consistency.stage import ConsistencyInputError, ConsistencyStage

H, W, FX, B, Z = 10, 20, 100.0, 0.04, 2.0
BLOCK = (slice(3, 6), slice(8, 11))  # rows 3-5, columns 8-10 of frame 0


def _rig() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k = np.array([[FX, 0, 9.5], [0, FX, 4.5], [0, 0, 1.0]])
    cams = np.zeros((3, 3, 4))
    cams[:, :, :3] = np.eye(3)
    cams[:, 0, 3] = -B * np.arange(3)
    depths = np.full((3, H, W), Z, dtype=np.float32)
    depths[0][BLOCK] = 2.5
    return depths, np.stack([k] * 3), cams


def test_exact_counts_with_a_planted_inconsistency() -> None:
    depths, ks, cams = _rig()
    valid, counts = consistency_masks(depths, ks, cams, ConsistencyOptions(min_agree=2, num_neighbours=0))
    # frame 0: both neighbours see columns 4..19 (16 x 10 = 160) minus the 9 planted pixels
    # frame 1: columns 2..17 seen by both (160) minus the 9 whose frame-0 match is planted (u + 2 in 8..10)
    # frame 2: columns 0..15 (160) minus the 9 that land on the block (u + 4 in 8..10)
    assert valid.reshape(3, -1).sum(1).tolist() == [151, 151, 151]
    assert not valid[0][BLOCK].any()
    assert counts[0, 0, 19] == 2 and counts[0, 0, 3] == 1 and counts[0, 0, 1] == 0
    one, _ = consistency_masks(depths, ks, cams, ConsistencyOptions(min_agree=1, num_neighbours=0))
    # one agreeing view: frame 0 is seen by frame 1 on columns 2..19 (180), minus the block; frame 1 by
    # frame 0 (u <= 17) or frame 2 (u >= 2): all 200, the block's matches saved by frame 2; frame 2: u <= 17
    assert one.reshape(3, -1).sum(1).tolist() == [171, 200, 180]


def test_tolerances() -> None:
    depths, ks, cams = _rig()
    depths[0][BLOCK] = Z * 1.005  # 0.5 % off: still rounds onto the same pixels
    loose, _ = consistency_masks(depths, ks, cams, ConsistencyOptions(rel_depth_tol=0.01, num_neighbours=0))
    tight, _ = consistency_masks(depths, ks, cams, ConsistencyOptions(rel_depth_tol=0.001, num_neighbours=0))
    assert loose[0].sum() == 160 and tight[0].sum() == 151
    # frame 1 against frame 0 alone: columns 0..17, the block's matches only within the loose tolerance
    pair = [
        agreement(depths[1], ks[1], cams[1], depths[0], ks[0], cams[0], ConsistencyOptions(rel_depth_tol=t))
        for t in (0.01, 0.001)
    ]
    assert [int(p.sum()) for p in pair] == [180, 171]


def test_movable_pixels_never_valid_and_never_vouch() -> None:
    depths, ks, cams = _rig()
    movers = np.zeros((3, H, W), dtype=bool)
    movers[1][:, 10] = True
    valid, _ = consistency_masks(depths, ks, cams, ConsistencyOptions(num_neighbours=0), excluded=movers)
    # frame 1 loses its column 10; frames 0 (u = 12) and 2 (u = 8) lose the pixels that land on it
    assert valid.reshape(3, -1).sum(1).tolist() == [141, 141, 141]
    assert not (valid & movers).any()


def test_neighbours_by_distance() -> None:
    _, _, cams = _rig()
    assert neighbours_by_distance(cams, 1) == [[1], [0], [1]]
    assert neighbours_by_distance(cams, 0) == [[1, 2], [0, 2], [1, 0]]


def _mvs_dir(tmp: Path, depths: np.ndarray | None) -> Path:
    _, ks, cams = _rig()
    images = [np.full((H, W, 3), 128, np.uint8)] * 3
    scene = Scene([f"{i:05d}.png" for i in range(3)], cams, ks, images=images, depths=depths)
    write_scene(tmp / "mvs" / "scene", scene)
    return tmp / "mvs"


def test_stage_writes_masks_and_zeroes_invalid_depth(tmp_path: Path) -> None:
    depths, _, _ = _rig()
    up = {"mvs": _mvs_dir(tmp_path, depths)}
    (tmp_path / "masks" / "masks").mkdir(parents=True)
    for i in range(3):
        m = np.zeros((H, W), np.uint8)
        if i == 1:
            m[:, 10] = 255
        cv2.imwrite(str(tmp_path / "masks" / "masks" / f"{i:05d}.png"), m)
    up["masks"] = tmp_path / "masks"
    out = tmp_path / "out"
    out.mkdir()
    stage = ConsistencyStage(ConsistencyStage.Config(num_neighbours=0))
    res = stage.process(ClipInput("c", "src"), {}, StageContext(tmp_path, out, up))
    assert res.status == Status.OK
    assert res.columns["valid_fraction"] == pytest.approx(3 * 141 / (3 * H * W))
    assert res.columns["frame_valid_min"] == pytest.approx(141 / (H * W))
    assert set(res.columns) <= {f.name for f in get_schema("consistency")}
    scene = read_scene(out / "scene")
    assert scene.masks is not None and scene.masks.reshape(3, -1).sum(1).tolist() == [141, 141, 141]
    assert np.array_equal(scene.depths > 0, scene.masks)
    assert (out / "counts.npz").is_file()


def test_stage_rejects_a_clip_with_too_few_valid_pixels(tmp_path: Path) -> None:
    depths, _, _ = _rig()
    depths[1] = 3.0  # frame 1 disagrees with everything: frames 0 and 2 have one agreeing view at most
    out = tmp_path / "out"
    out.mkdir()
    stage = ConsistencyStage(ConsistencyStage.Config(num_neighbours=0, min_valid_fraction=0.5))
    res = stage.process(ClipInput("c", "src"), {}, StageContext(tmp_path, out, {"mvs": _mvs_dir(tmp_path, depths)}))
    assert res.status == Status.REJECTED and "at least 50%" in (res.reason or "")
    assert res.columns["valid_fraction"] == 0.0


@pytest.mark.parametrize(
    ("upstream", "movers"),
    [
        ({}, False),
        ({"masks": {"masked_fraction": 0.001}}, False),
        ({"masks": {"masked_fraction": 0.02}}, True),
        ({"masks": {"masked_fraction": 0.0}, "prefilter": {"scene_dynamics": "Dynamic"}}, True),
    ],
)
def test_clips_with_movers_need_more_agreeing_frames(tmp_path: Path, upstream: dict, movers: bool) -> None:
    depths, _, _ = _rig()
    depths[1] = 3.0  # frames 0 and 2 agree with one neighbour (each other), frame 1 with none
    out = tmp_path / "out"
    out.mkdir()
    cfg = ConsistencyStage.Config(num_neighbours=0, min_agree=1, min_agree_with_movers=2, min_valid_fraction=0.0)
    res = ConsistencyStage(cfg).process(
        ClipInput("c", "src"), upstream, StageContext(tmp_path, out, {"mvs": _mvs_dir(tmp_path, depths)})
    )
    assert res.columns["movers"] is movers and res.columns["min_agree"] == (2 if movers else 1)
    # with one agreeing neighbour required, frames 0 and 2 keep their overlap; with two, nothing is left
    assert (res.columns["valid_fraction"] == 0.0) if movers else (res.columns["valid_fraction"] > 0.4)


def test_stage_without_depths_is_a_typed_error(tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    with pytest.raises(ConsistencyInputError):
        ConsistencyStage().process(
            ClipInput("c", "src"), {}, StageContext(tmp_path, out, {"mvs": _mvs_dir(tmp_path, None)})
        )
