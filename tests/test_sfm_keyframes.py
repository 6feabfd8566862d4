"""Keyframe selection (covisibility and direct matches along a video) and the incremental mapper on keyframes
with every other frame registered against them (pycolmap-synthesised cameras: same accuracy as mapping every
frame; a frame that cannot be registered sends the clip through the whole mapper)."""

from __future__ import annotations

import logging
from dataclasses import replace

import numpy as np
import pytest

from stages.sfm.database import build_database, make_camera
from stages.sfm.keyframes import KeyframeParams, covisibility, select_keyframes
from stages.sfm.mapper import MapperParams, run_mapper
from tests.test_sfm import _max_relative_rotation_error, _synthetic


def _chain(n: int, k: int, reach: int, direct: int) -> tuple[list[int], dict]:
    """``n`` frames of ``k`` keypoints whose tracks all last the whole clip (keypoint q of frame f continues
    keypoint q of frame f - 1); pairs up to ``reach`` frames apart share ``direct`` of them directly."""
    q = np.arange(k)
    matches = {}
    for a in range(n):
        for b in range(a + 1, min(n, a + reach + 1)):
            matches[(a, b)] = np.stack([q, q], 1) if b == a + 1 else np.stack([q[:direct], q[:direct]], 1)
    return [k] * n, matches


def test_covisibility_is_the_share_of_a_frames_tracks_the_other_sees():
    assert covisibility(np.array([1, 2, 3, 4]), np.array([2, 4, 9])) == 0.5
    assert covisibility(np.array([], np.int64), np.array([1])) == 0.0


def test_keyframes_skip_frames_only_as_far_as_direct_matches_reach():
    p = KeyframeParams(min_frames=5, max_gap=4, min_covisibility=0.6, min_matches=100)
    # direct matches reach 2 frames: every second frame, and the last one
    assert select_keyframes(*_chain(12, 300, reach=2, direct=150), p) == [0, 2, 4, 6, 8, 10, 11]
    # direct matches reach 6 frames: the largest gap allowed
    assert select_keyframes(*_chain(12, 300, reach=6, direct=150), p) == [0, 4, 8, 11]
    # too few direct matches: no frame is skipped, and every frame a keyframe means none
    assert select_keyframes(*_chain(12, 300, reach=4, direct=60), p) is None
    # 7 of 12 frames would be keyframes: more than half, so the clip is mapped whole when half is the most
    assert select_keyframes(*_chain(12, 300, reach=2, direct=150), replace(p, max_share=0.5)) is None
    # a clip shorter than min_frames is mapped whole
    assert select_keyframes(*_chain(4, 300, reach=4, direct=150), p) is None


def test_keyframes_skip_frames_only_while_most_tracks_go_on():
    """Half of every frame's tracks are long (keypoints 0-149, matched directly up to 4 frames apart), the
    other half last two frames (keypoints 150-299, linking frames 2m and 2m + 1): any two frames 2-4 apart
    share half of their tracks."""
    n, k = 12, 300
    long_q, short_q = np.arange(150), np.arange(150, 300)
    matches = {}
    for a in range(n):
        for b in range(a + 1, min(n, a + 5)):
            q = np.concatenate([long_q, short_q]) if (b == a + 1 and a % 2 == 0) else long_q
            matches[(a, b)] = np.stack([q, q], 1)
    shares = dict(min_frames=5, max_gap=4, min_matches=100)
    assert select_keyframes([k] * n, matches, KeyframeParams(min_covisibility=0.6, **shares)) is None
    assert select_keyframes([k] * n, matches, KeyframeParams(min_covisibility=0.5, **shares)) == [0, 4, 8, 11]


@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_mapping_keyframes_then_registering_the_rest_is_as_accurate_as_mapping_every_frame(tmp_path, noise):
    gt, gt_ids, data = _synthetic(n_frames=12, n_points=400, noise_px=noise)
    ids = build_database(tmp_path / "db.db", data, make_camera(640, 480))
    p = MapperParams(num_threads=1)
    whole = run_mapper(tmp_path / "db.db", tmp_path, p, tmp_path / "colmap.log")
    full = whole.models[0]
    keys = [*data.frames[::3], data.frames[-1]]
    run = run_mapper(tmp_path / "db.db", tmp_path, p, tmp_path / "colmap.log", keyframes=keys)
    rec = run.models[0]
    assert (whole.n_keyframes, run.n_keyframes) == (None, 5)
    assert rec.num_reg_images() == 12
    err, err_full = (_max_relative_rotation_error(r, ids, gt, gt_ids) for r in (rec, full))
    assert err < (1e-3 if noise == 0 else 0.2)
    assert err < max(2 * err_full, 1e-3)
    assert next(iter(rec.cameras.values())).focal_length == pytest.approx(500.0, rel=0.01 if noise else 1e-4)
    # every frame's points are triangulated: as many observations as the full model, within 2 %
    assert rec.compute_num_observations() == pytest.approx(full.compute_num_observations(), rel=0.02)


def test_a_frame_the_keyframe_model_cannot_register_sends_the_clip_through_the_whole_mapper(tmp_path, caplog):
    _, _, data = _synthetic(n_frames=10, n_points=400, noise_px=0.5)
    lost = 5  # 20 matches with frame 4 and none else: in the database, but too few for an absolute pose
    data.matches = {pair: (m[:20] if pair == (4, lost) else m) for pair, m in data.matches.items()}
    data.matches = {pair: m for pair, m in data.matches.items() if lost not in pair or pair == (4, lost)}
    build_database(tmp_path / "db.db", data, make_camera(640, 480))
    keys = [*data.frames[::2], data.frames[-1]]
    with caplog.at_level(logging.INFO, logger="stages.sfm.mapper"):
        run = run_mapper(tmp_path / "db.db", tmp_path, MapperParams(num_threads=1), tmp_path / "c.log", keys)
    assert run.models[0].num_reg_images() == 9
    assert "keyframe model left 1 frames unregistered; mapping every frame" in caplog.text
    # the whole-clip model registers no more (frame 5 has too few matches for either), so the keyframe
    # model is kept and the manifest's n_keyframes reports its keyframes
    assert run.n_keyframes == len(keys)


def test_a_given_calibration_stays_as_given_through_the_frames_between_keyframes(tmp_path):
    """The registration of the other frames and its global adjustment hold known intrinsics fixed, as both
    mappers do (a calib.txt is a label passed on unchanged)."""
    _, _, data = _synthetic(n_frames=12, n_points=400, noise_px=0.5)
    k = np.array([[505.0, 0.0, 319.5], [0.0, 505.0, 239.5], [0.0, 0.0, 1.0]])  # 1 % long and no k1: held anyway
    camera = make_camera(640, 480, k)
    build_database(tmp_path / "db.db", data, camera)
    keys = [*data.frames[::3], data.frames[-1]]
    p = MapperParams(refine_intrinsics=False, num_threads=1)
    rec = run_mapper(tmp_path / "db.db", tmp_path, p, tmp_path / "colmap.log", keyframes=keys).models[0]
    assert rec.num_reg_images() == 12
    np.testing.assert_array_equal(next(iter(rec.cameras.values())).params, np.array(camera.params))
