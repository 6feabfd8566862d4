"""Acceptance: ground truth evaluated against itself is perfect for every synthetic preset (through
the written layout and the ``annotate eval`` CLI), and a known perturbation of a written clip moves
the metrics the expected way."""

from __future__ import annotations

import json

import numpy as np
import pytest

from annotate.cli import main
from annotate.evaluation import evaluate_scene
from annotate.synth.clip import render_preset
from annotate.synth.presets import PRESET_NAMES
from annotate.synth.writer import write_suite
from stages.common.layout import read_scene, write_scene


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    out = tmp_path_factory.mktemp("suite")
    write_suite(out, size=(96, 72), n_frames=6)
    return out


def test_every_preset_is_perfect_against_itself(suite, capsys):
    capsys.readouterr()
    assert main(["eval", "--pred", str(suite / "gt"), "--gt", str(suite / "gt"), "--json"]) == 0
    rows = {r["clip_id"]: r for r in map(json.loads, capsys.readouterr().out.splitlines())}
    assert set(rows) == set(PRESET_NAMES)
    for name, r in rows.items():
        assert r["auc3"] == pytest.approx(100.0) and r["auc30"] == pytest.approx(100.0), name
        assert r["rra5"] == pytest.approx(100.0) and r["registered_fraction"] == pytest.approx(1.0), name
        assert r["delta125"] == pytest.approx(100.0) and r["absrel"] == pytest.approx(0.0, abs=1e-9), name


def test_scaled_and_rotated_world_with_one_bad_frame(suite, tmp_path):
    gt = read_scene(suite / "gt" / "static-orbit")
    pred = read_scene(suite / "gt" / "static-orbit")
    # the world scaled by 3 and rotated: poses change, metrics must not; depth scales by 3
    a = np.radians(20.0)
    rw = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    r, t = pred.cam_from_worlds[:, :, :3], pred.cam_from_worlds[:, :, 3]
    pred.cam_from_worlds = np.concatenate([r @ rw.T, 3.0 * t[..., None]], axis=-1)
    pred.depths = pred.depths * 3.0
    write_scene(tmp_path / "static-orbit", pred)
    m = evaluate_scene(read_scene(tmp_path / "static-orbit"), gt)
    assert m.auc3 == pytest.approx(100.0) and m.delta125 == pytest.approx(100.0) and m.absrel < 1e-6
    # rotate frame 2 by 10 degrees about its optical axis: its 5 pairs (of 15) fail at 3 and 5 degrees
    b = np.radians(10.0)
    rz = np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]])
    pred.cam_from_worlds[2] = np.concatenate([rz @ pred.cam_from_worlds[2][:, :3], pred.cam_from_worlds[2][:, 3:]], 1)
    m = evaluate_scene(pred, gt)
    assert m.rra5 == pytest.approx(100.0 * 10 / 15)
    assert m.auc5 == pytest.approx(100.0 * 10 / 15)
    assert m.auc30 == pytest.approx(100.0 * (10 + 5 * 20 / 30) / 15, abs=100.0 * 5 / 15 / 30 + 1e-9)


def test_render_is_its_own_ground_truth_in_memory():
    clip = render_preset("dynamic-people", seed=3, n_frames=5, size=(96, 72))
    scene = clip.to_scene()
    m = evaluate_scene(scene, scene)
    assert (m.auc3, m.delta125, m.absrel) == (pytest.approx(100.0), pytest.approx(100.0), pytest.approx(0.0))
