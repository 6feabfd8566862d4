"""Self-supervised stage: view transforms and their inverses, the EMA teacher, frozen heads, a short run."""

from __future__ import annotations

import json
import shutil

import numpy as np
import torch
from safetensors.torch import load_file

from annotate.cli import main as cli
from annotate.trainer.geometry import project
from annotate.trainer.selfsup import SelfSupConfig, ema_update, frame_folders, train_selfsup
from annotate.trainer.views import View, quarter_turn, relative_cameras


def test_a_quarter_turn_of_the_image_is_a_rotation_of_the_camera():
    h, w = 6, 10
    k = torch.tensor([[8.0, 0, w / 2], [0, 9.0, h / 2], [0, 0, 1]])
    ext = torch.cat([torch.eye(3), torch.zeros(3, 1)], dim=1)
    point = torch.tensor([[0.4, -0.2, 2.0]])
    uv, _ = project(point, ext, k)
    col, row = int(uv[0, 0]), int(uv[0, 1])
    image = torch.zeros(1, 1, h, w)
    image[0, 0, row, col] = 1.0
    for turns in range(4):
        view = View(perm=torch.arange(1), k=turns)
        rotated = view.apply(image)[0, 0]
        r2, c2 = (int(i) for i in torch.nonzero(rotated)[0])
        # The rotated image's camera: Rz @ E, and intrinsics with the axes (and the image size) swapped.
        rh, rw = rotated.shape
        fx, fy = (k[1, 1], k[0, 0]) if turns % 2 else (k[0, 0], k[1, 1])
        k2 = torch.tensor([[fx, 0, rw / 2], [0, fy, rh / 2], [0, 0, 1]])
        uv2, _ = project(point, quarter_turn(turns) @ ext, k2)
        assert (int(uv2[0, 1]), int(uv2[0, 0])) == (r2, c2), turns
        assert torch.allclose(view.restore_cameras((quarter_turn(turns) @ ext)[None]), ext[None], atol=1e-6)


def test_restoring_a_view_inverts_it():
    g = torch.Generator().manual_seed(0)
    images = torch.rand(4, 3, 32, 48, generator=g)
    grid, start = (2, 3), 5
    tokens = torch.rand(4, start + 6, 8, generator=g)
    fov = torch.rand(4, 2, generator=g)
    for turns in range(4):
        view = View(perm=torch.tensor([2, 0, 3, 1]), k=turns)
        maps = view.apply(images).permute(0, 2, 3, 1)  # [S, H', W', 3]
        assert torch.equal(view.restore_maps(maps).permute(0, 3, 1, 2), images)
        grid_view = (grid[1], grid[0]) if turns % 2 else grid
        patches = tokens[:, start:].reshape(4, *grid, 8)
        viewed = torch.rot90(patches[view.perm], turns, dims=(1, 2)).reshape(4, -1, 8)
        viewed = torch.cat([tokens[view.perm, :start], viewed], dim=1)
        assert viewed.shape[1] == start + grid_view[0] * grid_view[1]
        assert torch.equal(view.restore_tokens(viewed, grid, start), tokens)
        shown = fov[view.perm].flip(-1) if turns % 2 else fov[view.perm]
        assert torch.equal(view.restore_fov(shown), fov)


def test_relative_cameras_ignore_the_world_frame_and_scale():
    g = torch.Generator().manual_seed(1)
    rot = torch.linalg.qr(torch.randn(3, 3, 3, generator=g))[0]
    rot = rot * torch.det(rot)[:, None, None]
    ext = torch.cat([rot, torch.randn(3, 3, 1, generator=g)], dim=-1)
    world = torch.linalg.qr(torch.randn(3, 3, generator=g))[0]
    world = world * torch.det(world)
    moved = torch.cat([ext[..., :3] @ world, 2.5 * (ext[..., 3:] + ext[..., :3] @ torch.ones(3, 1))], dim=-1)
    assert torch.allclose(relative_cameras(moved), relative_cameras(ext), atol=1e-5)


def test_ema_moves_the_teacher_by_one_minus_momentum():
    teacher, student = torch.nn.Linear(3, 2), torch.nn.Linear(3, 2)
    before = teacher.weight.detach().clone()
    ema_update(teacher, student, 0.9)
    assert torch.allclose(teacher.weight, 0.9 * before + 0.1 * student.weight)


def test_a_short_selfsup_run_keeps_the_heads_and_trains_the_backbone(tmp_path):
    synth = tmp_path / "synth"
    assert cli(["synth", str(synth), "--preset", "static-orbit", "--frames", "4", "--size", "64x48"]) == 0
    frames = tmp_path / "work" / "clips" / "clip-a" / "ingest-0000" / "frames"
    shutil.copytree(synth / "frames" / "static-orbit", frames)
    assert frame_folders([tmp_path / "work"]) == [frames]
    init = tmp_path / "init"
    assert cli(["train", "--data", str(synth), "--out", str(init), "--set", "steps=1",
                "--set", "sample.pixel_area=1536", "--set", "sample.frames=[2,2]"]) == 0  # fmt: skip
    cfg = SelfSupConfig(init_from=str(init), steps=3, frames=(2, 3), pixel_area=1536, momentum=0.5, checkpoint_every=3)
    last = train_selfsup(cfg, [tmp_path / "work"], tmp_path / "ssl")
    start = load_file(str(sorted((init / "checkpoints").glob("step-*"))[-1] / "model.safetensors"))
    student = load_file(str(last / "model.safetensors"))
    teacher = load_file(str(last / "teacher.safetensors"))
    heads = [k for k in start if k.startswith(("camera_head.", "dense_head."))]
    assert heads and all(torch.equal(student[k], start[k]) and torch.equal(teacher[k], start[k]) for k in heads)
    moved = [k for k in start if k.startswith("aggregator.frame_blocks") and not torch.equal(student[k], start[k])]
    assert moved
    k = moved[0]
    assert 0 < (teacher[k] - start[k]).abs().max() < (student[k] - start[k]).abs().max() * 1.01
    lines = (tmp_path / "ssl" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) >= 2 and all(np.isfinite(float(v)) for v in eval_json(lines[-1]).values())


def eval_json(line: str) -> dict:
    return {k: v for k, v in json.loads(line).items() if isinstance(v, int | float)}
