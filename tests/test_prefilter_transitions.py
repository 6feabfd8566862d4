"""Shot transitions in videos: candidate cuts are confirmed only where the scene does not continue
(verified SIFT geometry, then colours), dissolves are found as blends, and real continuous footage
encoded as video reports none. Frames: source frame indices of the videos."""

from __future__ import annotations

from pathlib import Path

import pytest

from annotate.synth.video import encode_image_folder
from stages.prefilter.heuristic.transitions import find_transitions
from stages.prefilter.stage import Config

SHOT_STARTS = [0, 30, 76, 137, 187, 242]
SEQUENCES = {
    "kitti": "kitti_odometry_seq_a/image_l",
    "icl": "icl_nuim_livingroom1_clean_open3d/image",
    "fox": "instant_ngp_fox/images",
    "strecha": "strecha_fountain_p11/images",
}
#: the real sequences' flow-residual candidates that the continuity test must refute (the fox's phone
#: video has frames removed upstream, which leaves fast jumps and one 44-degree viewpoint jump)
MIN_FOX_CANDIDATES = 3
#: a confirmed cut's colour jump over the configured bar, at least
COLOUR_MARGIN = 1.2


def test_bikes_cuts_are_confirmed_at_the_shot_starts(shared_data):
    cfg = Config()
    tr = find_transitions(cfg, str(shared_data / "video_shot_cuts_bikes/bikes.mp4"), "video", [])
    assert tr.cut_frames == SHOT_STARTS[1:]
    assert tr.dissolves == [] and tr.obstructions == []
    assert tr.scores["cut_colour_jump_min"] > COLOUR_MARGIN * cfg.cut_colour_ratio


@pytest.fixture(scope="module")
def sequence_videos(shared_data, tmp_path_factory) -> dict[str, Path]:
    out = tmp_path_factory.mktemp("sequences")
    videos = {}
    for name, rel in SEQUENCES.items():
        videos[name] = out / f"{name}.mp4"
        encode_image_folder(shared_data / rel, videos[name], fps=10.0, max_side=Config().work_side)
    return videos


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SEQUENCES))
def test_real_sequences_as_10fps_videos_have_no_transitions(sequence_videos, name):
    tr = find_transitions(Config(), str(sequence_videos[name]), "video", [])
    assert tr.cut_frames == [], tr.scores
    assert tr.dissolves == [] and tr.obstructions == [], tr
    if name == "fox":
        assert tr.scores["cut_candidates"] >= MIN_FOX_CANDIDATES  # the residual alone would report cuts
