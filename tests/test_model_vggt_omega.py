"""VGGT-Ω in our own code: parity with the upstream fixture, the released checkpoint's keys, loading, structure."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from parity import assert_matches_fixture
from safetensors.torch import save_file

from annotate.trainer.model import pose_encoding
from annotate.trainer.model.accounting import activation_bytes, aggregator_flops
from annotate.trainer.model.baseline import VGGTStyle
from annotate.trainer.model.checkpoint import OMEGA_PRE_RELEASE_RENAMES, CheckpointMismatch
from annotate.trainer.model.encoder import EncoderConfig, VisionEncoder, load_encoder_weights
from annotate.trainer.model.parity import fixture_outputs
from annotate.trainer.model.vggt_omega import VGGTOmega, preset

REFERENCE = Path("../shared/reference")
PARITY = REFERENCE / "parity" / "vggt_omega"

# Tolerances of the fixture's README: 10x the float32-vs-float64 error of the upstream model, rounded up.
PARITY_ATOL = {
    "pose_enc": 1e-5,
    "depth": 1e-5,
    "depth_conf": 1e-6,
    "camera_and_register_tokens": 1e-5,
    "aggregator.layer_00": 1e-4,
    "aggregator.layer_02": 1e-4,
    "aggregator.layer_03": 1e-4,
    "aggregator.layer_04": 1e-4,
    "patch_embed.x_norm_patchtokens": 1e-4,
    "decoded.extrinsics": 1e-5,
    "decoded.intrinsics": 1e-3,
}
RELEASED_PARAMETERS = 1_143_814_185


def test_parity_vggt_omega_reproduces_upstream_outputs():
    ours, reference = fixture_outputs(PARITY)
    assert_matches_fixture(ours, reference, PARITY_ATOL)


def test_checkpoint_keys_match_the_released_vggt_omega_listing():
    listing = json.loads((REFERENCE / "checkpoints" / "vggt_omega_state_dict.json").read_text())
    with torch.device("meta"):
        model = VGGTOmega(preset("1b"))
    ours = {k: [list(v.shape), str(v.dtype).removeprefix("torch.")] for k, v in model.state_dict().items()}
    assert ours == listing
    assert sum(p.numel() for p in model.parameters()) == RELEASED_PARAMETERS
    buffers = {k for k, _ in model.named_buffers() if k in ours}
    assert len([k for k in buffers if k.endswith("bias_mask")]) == 76
    assert {"aggregator.rope_embed.periods", "aggregator.patch_embed.rope_embed.periods"} <= buffers


def _tiny_images(frames: int = 3, h: int = 32, w: int = 48, seed: int = 0) -> torch.Tensor:
    return torch.rand(1, frames, 3, h, w, generator=torch.Generator().manual_seed(seed))


def test_checkpoint_roundtrip_and_clear_errors(tmp_path):
    torch.manual_seed(0)
    model = VGGTOmega(preset("tiny")).eval()
    images = _tiny_images()
    with torch.no_grad():
        expected = model(images)["depth"]
    state = model.state_dict()

    torch.save({"model": state}, tmp_path / "wrapped.pt")
    loaded = VGGTOmega(preset("tiny")).eval()
    loaded.load_weights(tmp_path / "wrapped.pt")
    with torch.no_grad():
        assert torch.equal(loaded(images)["depth"], expected)

    # A file in the pre-release key names loads into the released names.
    inverse = {}
    for key, value in state.items():
        for old, new in OMEGA_PRE_RELEASE_RENAMES:
            if key.startswith(new) and old != "camera_head.token_norm.":
                key = old + key[len(new) :]
                break
        inverse[key] = value
    inverse = {
        ("camera_head.extra_attention_pre_norm." + k.removeprefix("camera_head.token_norm."))
        if k.startswith("camera_head.token_norm.")
        else ("camera_head.token_norm." + k.removeprefix("camera_head.trunk_norm."))
        if k.startswith("camera_head.trunk_norm.")
        else k: v
        for k, v in inverse.items()
    }
    assert any(k.startswith("aggregator.global_blocks.") for k in inverse)
    save_file({k: v.contiguous() for k, v in inverse.items()}, str(tmp_path / "pre_release.safetensors"))
    renamed = VGGTOmega(preset("tiny")).eval()
    renamed.load_weights(tmp_path / "pre_release.safetensors")
    with torch.no_grad():
        assert torch.equal(renamed(images)["depth"], expected)

    broken = dict(state)
    broken.pop("camera_head.camera_branch.0.weight")
    broken["dense_head.extra.weight"] = torch.zeros(1)
    broken["aggregator.camera_token"] = torch.zeros(1, 2, 1, 64)
    torch.save(broken, tmp_path / "broken.pt")
    with pytest.raises(CheckpointMismatch) as err:
        VGGTOmega(preset("tiny")).load_weights(tmp_path / "broken.pt")
    assert err.value.missing == ["camera_head.camera_branch.0.weight"]
    assert err.value.unexpected == ["dense_head.extra.weight"]
    assert [k for k, _, _ in err.value.shapes] == ["aggregator.camera_token"]
    assert "camera_head.camera_branch.0.weight" in str(err.value)
    with pytest.raises(ValueError, match="does not exist"):
        VGGTOmega(preset("tiny")).load_weights(tmp_path / "missing.pt")


def test_encoder_loads_a_local_dinov3_state_dict(tmp_path):
    cfg = EncoderConfig(embed_dim=64, depth=2, num_heads=2)
    torch.manual_seed(1)
    source = VisionEncoder(cfg).eval()
    state = {f"backbone.{k}": v for k, v in source.state_dict().items() if not k.endswith("bias_mask")}
    state["backbone.local_cls_norm.weight"] = torch.ones(64)
    torch.save(state, tmp_path / "dinov3_vit.pth")
    target = VisionEncoder(cfg).eval()
    load_encoder_weights(target, tmp_path / "dinov3_vit.pth")
    x = torch.rand(2, 3, 32, 48)
    with torch.no_grad():
        assert torch.equal(target(x), source(x))
    assert target(x).shape == (2, 6, 64)


def test_register_attention_touches_only_camera_and_register_tokens():
    torch.manual_seed(0)
    for layers, kinds in (((), "global"), ("all", "register")):
        cfg = preset("tiny").with_register_layers(layers)
        model = VGGTOmega(cfg).eval()
        with torch.no_grad():
            tokens = model(_tiny_images(), return_tokens=True)["tokens"]
        start, c = model.aggregator.patch_start, cfg.embed_dim
        for i in cfg.cached_layers:
            frame, inter = tokens[i][..., :c], tokens[i][..., c:]
            same_patches = torch.equal(frame[:, :, start:], inter[:, :, start:])
            assert same_patches == (kinds == "register"), (layers, i)
            assert not torch.equal(frame[:, :, :start], inter[:, :, :start])
        assert all(model.aggregator.attention_kind(i) == kinds for i in range(cfg.depth))


def test_non_reference_frames_are_permutation_equivariant():
    torch.manual_seed(0)
    model = VGGTOmega(preset("tiny")).eval()
    images = _tiny_images(frames=4)
    order = torch.tensor([0, 3, 1, 2])
    with torch.no_grad():
        out, permuted = model(images), model(images[:, order])
    for key in ("pose_enc", "depth"):
        assert torch.allclose(permuted[key], out[key][:, order], atol=1e-5)
    # The reference frame is distinguished: moving another frame first changes every prediction.
    with torch.no_grad():
        swapped = model(images[:, torch.tensor([1, 0, 2, 3])])
    assert (swapped["pose_enc"][:, 1] - out["pose_enc"][:, 0]).abs().max() > 1e-4


def test_activation_checkpointing_gives_the_same_gradients():
    torch.manual_seed(0)
    plain = VGGTOmega(preset("tiny"))
    ckpt = VGGTOmega(preset("tiny", checkpointing=True))
    ckpt.load_state_dict(plain.state_dict())
    images = _tiny_images()
    grads = []
    for model in (plain, ckpt):
        out = model(images)
        (out["depth"].mean() + out["depth_conf"].mean() + out["pose_enc"].square().mean()).backward()
        grads.append(torch.cat([p.grad.flatten() for p in model.parameters()]))
    assert torch.allclose(grads[0], grads[1], atol=1e-6, rtol=1e-5)


def test_output_shapes_and_bad_input():
    model = VGGTOmega(preset("tiny")).eval()
    with torch.no_grad():
        out = model(torch.rand(2, 3, 32, 48))
    assert out["pose_enc"].shape == (1, 2, 9)
    assert out["depth"].shape == (1, 2, 32, 48, 1) and bool((out["depth"] > 0).all())
    assert out["depth_conf"].shape == (1, 2, 32, 48) and bool((out["depth_conf"] > 1).all())
    assert out["camera_and_register_tokens"].shape == (1, 2, 17, 256)
    assert bool((out["pose_enc"][..., 7:] >= 0.01).all())
    with pytest.raises(ValueError, match="multiple of the patch size"):
        model(torch.rand(2, 3, 30, 48))
    with pytest.raises(ValueError, match="RGB"):
        model(torch.rand(1, 2, 4, 32, 48))
    with pytest.raises(ValueError, match="unknown VGGT-Ω preset"):
        preset("3b")
    with pytest.raises(ValueError, match="outside"):
        VGGTOmega(preset("tiny", register_layers=(7,)))


def test_pose_encoding_round_trip():
    g = torch.Generator().manual_seed(0)
    q = torch.randn(64, 4, generator=g)
    q = q / q.norm(dim=-1, keepdim=True)
    q = torch.where(q[:, 3:] < 0, -q, q)
    enc = torch.cat([torch.randn(64, 3, generator=g), q, 0.3 + torch.rand(64, 2, generator=g)], dim=-1).double()
    extrinsics, intrinsics = pose_encoding.decode(enc, (240, 320))
    rot = extrinsics[..., :3]
    assert torch.allclose(rot @ rot.transpose(-1, -2), torch.eye(3, dtype=torch.float64).expand(64, 3, 3), atol=1e-12)
    assert torch.allclose(intrinsics[:, 0, 2], torch.full((64,), 160.0, dtype=torch.float64))
    assert torch.allclose(pose_encoding.encode(extrinsics, intrinsics, (240, 320)), enc, atol=1e-10)


@pytest.mark.slow
def test_register_attention_flops_and_training_memory():
    """Accounting on the meta device: the figures of docs/benchmarks.md, as bounds."""
    flops = {}
    for name, layers in (("default", None), ("global", "none"), ("register", "all")):
        cfg = preset("1b") if layers is None else preset("1b").with_register_layers(layers)
        flops[name] = aggregator_flops(lambda cfg=cfg: VGGTOmega(cfg).aggregator, 24, 512, 512)
    blocks = {k: v["attention_blocks"].total for k, v in flops.items()}
    # 5 of 24 global layers removed: each is ~81 % of its block's FLOPs at 24 x 1,041 tokens, so ~17 % saved.
    assert 0.15 < 1 - blocks["default"] / blocks["global"] < 5 / 24
    assert 1 - blocks["register"] / blocks["global"] > 0.75
    for name in ("tiny", "200m"):
        ours = activation_bytes(lambda name=name: VGGTOmega(preset(name, checkpointing=True)), 24, 512, 512)
        vggt = activation_bytes(lambda name=name: VGGTStyle(preset(name, checkpointing=True)), 24, 512, 512)
        assert ours / vggt <= 0.4, name
