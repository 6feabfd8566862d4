"""Training losses and ground-truth normalisation on an analytic scene: cameras looking at a textured plane."""

from __future__ import annotations

import math

import torch

from annotate.trainer.geometry import normalise_targets, project, unproject
from annotate.trainer.losses import LossConfig, camera_loss, training_loss
from annotate.trainer.matching import MatchConfig, fundamental, sample_pairs, sampson
from annotate.trainer.model import pose_encoding

H, W, PATCH = 96, 128, 16
ZERO_TOL = 1e-6  # float64 round-off of an exact prediction


def _rot(yaw: float, pitch: float) -> torch.Tensor:
    cy, sy, cp, sp = math.cos(yaw), math.sin(yaw), math.cos(pitch), math.sin(pitch)
    ry = torch.tensor([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]], dtype=torch.float64)
    rx = torch.tensor([[1, 0, 0], [0, cp, -sp], [0, sp, cp]], dtype=torch.float64)
    return rx @ ry


def plane_scene(frames: int = 3, world_scale: float = 1.0):
    """Cameras ``[1, S, 3, 4]`` translating and turning in front of the plane z = 5, with exact depth."""
    k = torch.tensor([[120.0, 0, W / 2], [0, 120.0, H / 2], [0, 0, 1]], dtype=torch.float64)
    exts = []
    for s in range(frames):
        rot = _rot(0.04 * s, -0.03 * s)
        centre = torch.tensor([0.3 * s, -0.1 * s, 0.2 * s], dtype=torch.float64)
        exts.append(torch.cat([rot, (-rot @ centre)[:, None]], dim=1))
    ext = torch.stack(exts)[None]
    ext = torch.cat([ext[..., :3], ext[..., 3:] * world_scale], dim=-1)
    intr = k.expand(1, frames, 3, 3).clone()
    # Depth of the plane z = 5 * world_scale along each pixel ray.
    ones = torch.ones(1, frames, H, W, dtype=torch.float64)
    pts = unproject(ones, ext, intr)  # points at depth 1
    centres = unproject(torch.zeros_like(ones), ext, intr)  # camera centres
    dirs = pts - centres
    lam = (5.0 * world_scale - centres[..., 2]) / dirs[..., 2]
    depth = lam  # the ray at depth 1 has z = 1 in the camera, so lambda is the z-depth
    world = centres + lam[..., None] * dirs
    texture = (
        0.5 + 0.25 * torch.sin(world[..., 0] * 3 / world_scale) + 0.25 * torch.cos(world[..., 1] * 5 / world_scale)
    )
    images = torch.stack([texture, texture.roll(7, -1), 1 - texture], dim=2).clamp(0, 1)
    return depth, torch.ones_like(depth, dtype=torch.bool), ext, intr, images


def test_normalisation_puts_frame_zero_at_identity_and_points_at_unit_mean_distance():
    depth, valid, ext, intr, _ = plane_scene()
    t = normalise_targets(depth, valid, ext, intr)
    eye = torch.cat([torch.eye(3, dtype=torch.float64), torch.zeros(3, 1, dtype=torch.float64)], dim=1)
    assert torch.allclose(t.extrinsics[0, 0], eye, atol=1e-12)
    assert abs(t.points.norm(dim=-1)[t.valid].mean().item() - 1.0) < 1e-9
    # Scaling the world and moving its origin changes nothing after normalisation.
    depth3, valid3, ext3, intr3, _ = plane_scene(world_scale=3.0)
    t3 = normalise_targets(depth3, valid3, ext3, intr3)
    assert torch.allclose(t3.depth, t.depth, atol=1e-9)
    assert torch.allclose(t3.extrinsics, t.extrinsics, atol=1e-9)
    assert abs(t3.scale.item() / t.scale.item() - 3.0) < 1e-9
    shift = torch.tensor([[0.0], [2.0], [-1.0]], dtype=torch.float64)
    moved = torch.cat([ext[..., :3], ext[..., 3:] - ext[..., :3] @ shift], dim=-1)  # world origin moved by -shift
    tm = normalise_targets(depth, valid, moved, intr)
    assert torch.allclose(tm.points, t.points, atol=1e-9)


def test_an_exact_prediction_has_zero_regression_losses():
    depth, valid, ext, intr, images = plane_scene()
    valid[:, :, :5] = False  # invalid pixels never contribute
    t = normalise_targets(depth, valid, ext, intr)
    out = {
        "pose_enc": pose_encoding.encode(t.extrinsics, intr, (H, W)),
        "depth": torch.where(valid, t.depth, torch.full_like(t.depth, 1e3))[..., None],
        "depth_conf": torch.ones_like(t.depth),
    }
    parts = training_loss(out, t, intr, images, LossConfig(match=0.0))
    for name in ("camera", "depth", "point", "loss"):
        assert abs(parts[name].item()) < ZERO_TOL, (name, parts[name].item())
    # A 10 % depth error costs 10 % relative error plus the gradient of the error field.
    out["depth"] = out["depth"] * 1.1
    worse = training_loss(out, t, intr, images, LossConfig(match=0.0))
    assert worse["depth"].item() > 0.05 and worse["point"].item() > 0.05
    assert abs(worse["camera"].item()) < ZERO_TOL


def test_camera_loss_is_the_mean_l1_of_each_part():
    target = torch.zeros(1, 2, 9)
    pred = target.clone()
    pred[..., 0] = 0.3  # one translation component of three
    pred[..., 7:] = 0.1
    assert abs(camera_loss(pred, target).item() - (0.3 / 3 + 0.1)) < 1e-7


def test_confidence_gets_a_gradient_and_lowers_the_loss_where_errors_are_small():
    depth, valid, ext, intr, images = plane_scene()
    t = normalise_targets(depth, valid, ext, intr)
    conf = torch.full_like(t.depth, 1.5, requires_grad=True)
    out = {
        "pose_enc": pose_encoding.encode(t.extrinsics, intr, (H, W)),
        "depth": t.depth[..., None],
        "depth_conf": conf,
    }
    parts = training_loss(out, t, intr, images, LossConfig(match=0.0))
    parts["loss"].backward()
    assert bool((conf.grad < 0).all())  # zero error: only -α log c acts, pushing confidence up


def test_matching_pairs_follow_the_geometry():
    torch.manual_seed(0)
    depth, valid, ext, intr, images = plane_scene(frames=3)
    t = normalise_targets(depth, valid, ext, intr)
    cfg = MatchConfig(frame_pairs=6, queries=8)
    pairs = sample_pairs(t, intr, images, PATCH, cfg)
    assert pairs is not None
    _, i, qp, j, tp, positive = pairs
    assert int(positive.sum()) >= 10 and int((~positive).sum()) >= 5
    gw = W // PATCH
    for k in torch.nonzero(positive).squeeze(-1).tolist():
        # The query patch's centre, moved by the true geometry, lands within a patch of the target patch.
        r, c = divmod(int(qp[k]), gw)
        y, x = int((r + 0.5) * PATCH), int((c + 0.5) * PATCH)
        uv, _ = project(t.points[0, i[k], y, x][None], t.extrinsics[0, j[k]], intr[0, j[k]])
        tr, tc = divmod(int(tp[k]), gw)
        target_centre = torch.tensor([(tc + 0.5) * PATCH, (tr + 0.5) * PATCH], dtype=torch.float64)
        assert (uv[0] - target_centre).abs().max() <= 1.5 * PATCH
    f = fundamental(t.extrinsics[0, 0], intr[0, 0], t.extrinsics[0, 1], intr[0, 1])
    x0 = torch.tensor([[60.5, 40.5, 1.0]], dtype=torch.float64)
    p0 = unproject(t.depth, t.extrinsics, intr)[0, 0, 40, 60][None]
    uv, _ = project(p0, t.extrinsics[0, 1], intr[0, 1])
    x1 = torch.cat([uv, torch.ones(1, 1, dtype=torch.float64)], dim=-1)
    assert sampson(f, x0, x1).item() < 1e-6  # a true correspondence lies on its epipolar line


def test_full_objective_on_a_tiny_model_is_finite_and_reaches_every_head():
    from annotate.trainer.model.vggt_omega import VGGTOmega, preset

    torch.manual_seed(0)
    depth, valid, ext, intr, images = (x.float() if x.is_floating_point() else x for x in plane_scene(frames=3))
    t = normalise_targets(depth, valid, ext, intr)
    model = VGGTOmega(preset("tiny"))
    out = model(images, return_tokens=True)
    parts = training_loss(out, t, intr, images, LossConfig())
    assert all(bool(torch.isfinite(v)) for v in parts.values())
    assert parts["match"].item() > 0
    parts["loss"].backward()
    for name in (
        "camera_head.camera_branch.2.weight",
        "dense_head.proj.weight",
        "dense_head.proj_conf.weight",
        "aggregator.inter_frame_blocks.3.mlp.fc2.weight",
    ):
        grad = dict(model.named_parameters())[name].grad
        assert grad is not None and grad.abs().sum() > 0, name
