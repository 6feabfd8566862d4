"""The original VGGT in our own code: parity with the upstream fixture and VGGT-1B's checkpoint keys."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch
from parity import assert_matches_fixture

from annotate.trainer.model.checkpoint import CheckpointMismatch
from annotate.trainer.model.parity import fixture_outputs, vggt_config
from annotate.trainer.model.vggt import VGGT
from annotate.trainer.model.vggt_input import plan, preprocess

REFERENCE = Path("../shared/reference")
PARITY = REFERENCE / "parity" / "vggt"

# Tolerances of the fixture's README: 10x the float32-vs-float64 error of the upstream model, rounded up.
PARITY_ATOL = {
    "pose_enc": 1e-5,
    "depth": 1e-6,
    "depth_conf": 1e-5,
    "world_points": 1e-6,
    "world_points_conf": 1e-5,
    **{f"pose_enc_iter_{i}": 1e-5 for i in range(4)},
    **{f"aggregator.layer_{i:02d}": 1e-4 for i in range(5)},
    "patch_embed.x_norm_patchtokens": 1e-4,
    "decoded.extrinsics": 1e-5,
    "decoded.intrinsics": 1e-3,
}
VGGT_1B_PARAMETERS_WITHOUT_TRACK_HEAD = 1_256_537_516 - 65_941_396


def test_parity_vggt_reproduces_upstream_outputs():
    ours, reference = fixture_outputs(PARITY)
    assert_matches_fixture(ours, reference, PARITY_ATOL)


def test_checkpoint_keys_match_the_vggt_1b_listing():
    listing = json.loads((REFERENCE / "checkpoints" / "vggt_1b_state_dict.json").read_text())
    without_track = {k: v for k, v in listing.items() if not k.startswith("track_head.")}
    with torch.device("meta"):
        model = VGGT()
    ours = {k: [list(v.shape), str(v.dtype).removeprefix("torch.")] for k, v in model.state_dict().items()}
    assert ours == without_track
    assert len(listing) - len(without_track) > 0
    assert sum(p.numel() for p in model.parameters()) == VGGT_1B_PARAMETERS_WITHOUT_TRACK_HEAD


def test_vggt_loads_a_file_with_track_head_keys_and_rejects_a_foreign_one(tmp_path):
    torch.manual_seed(0)
    cfg = vggt_config(PARITY)
    model = VGGT(cfg).eval()
    state = dict(model.state_dict())
    state["track_head.tracker.flow_head.weight"] = torch.zeros(130, 384)
    torch.save(state, tmp_path / "model.pt")
    loaded = VGGT(cfg).eval()
    loaded.load_weights(tmp_path / "model.pt")
    images = torch.rand(2, 3, 28, 42)
    with torch.no_grad():
        assert torch.equal(loaded(images)["depth"], model(images)["depth"])
    state.pop("aggregator.patch_embed.pos_embed")
    torch.save(state, tmp_path / "cut.pt")
    with pytest.raises(CheckpointMismatch, match=r"aggregator\.patch_embed\.pos_embed"):
        VGGT(cfg).load_weights(tmp_path / "cut.pt")
    with pytest.raises(ValueError, match="multiple of the patch size"):
        model(torch.rand(2, 3, 30, 42))


@pytest.mark.parametrize("frame_hw", [(480, 640), (640, 480), (375, 1242), (518, 518)])
@pytest.mark.parametrize("mode", ["crop", "pad"])
def test_intrinsics_survive_the_resize_and_crop_exactly(frame_hw, mode):
    geo = plan(frame_hw, mode)
    h, w = geo.model_hw
    assert h % 14 == 0 and w % 14 == 0 and max(h, w) <= 518
    k = np.array([[700.0, 0, frame_hw[1] / 2 - 0.5 + 3.2], [0, 690.0, frame_hw[0] / 2 - 0.5 - 1.7], [0, 0, 1]])
    assert np.abs(geo.intrinsics_to_frame(geo.intrinsics_to_model(k)) - k).max() < 1e-9
    # A point seen at frame pixel u (centres at integer coordinates) is seen at geo.to_model(u + 0.5) in the input.
    points = np.array([[0.3, -0.2, 2.0], [-1.0, 0.5, 5.0], [0.0, 0.0, 1.0]])
    uv_frame = (points @ k.T)[:, :2] / points[:, 2:] + 0.5
    uv_model = (points @ geo.intrinsics_to_model(k).T)[:, :2] / points[:, 2:]
    assert np.abs(geo.to_model(uv_frame) - uv_model).max() < 1e-6
    # VGGT's own cameras (principal point at the input's centre) land at the frame's centre after a centred crop.
    k_model = np.array([[400.0, 0, w / 2], [0, 400.0, h / 2], [0, 0, 1]])
    back = geo.intrinsics_to_frame(k_model)
    assert abs(back[0, 2] - (frame_hw[1] / 2 - 0.5)) < 1e-6 and abs(back[1, 2] - (frame_hw[0] / 2 - 0.5)) < 1e-6


def test_preprocess_matches_upstream_sizes_and_padding():
    frames = [np.full((480, 640, 3), 200, np.uint8), np.zeros((480, 640, 3), np.uint8)]
    images, geo = preprocess(frames, "crop")
    assert images.shape == (2, 3, 392, 518) and geo.model_hw == (392, 518)
    assert abs(images[0].mean().item() - 200 / 255) < 1e-6 and 0.0 <= images.min() <= images.max() <= 1.0
    tall, geo_tall = preprocess([np.zeros((640, 480, 3), np.uint8)], "crop")
    assert tall.shape == (1, 3, 518, 518) and geo_tall.y0 == (686 - 518) // 2
    padded, geo_pad = preprocess([np.zeros((640, 480, 3), np.uint8)], "pad")
    assert padded.shape == (1, 3, 518, 518)
    assert padded[0, :, :, :10].min().item() == 1.0  # white padding left and right of the 392-px-wide frame
    assert geo_pad.model_hw == (518, 518)
    with pytest.raises(ValueError, match="share a size"):
        preprocess([np.zeros((4, 4, 3), np.uint8), np.zeros((4, 6, 3), np.uint8)])
