"""``annotate gt convert`` and ``annotate eval`` end to end through ``annotate.cli.main``."""

from __future__ import annotations

import importlib.util
import json
import logging
import math
from pathlib import Path

import numpy as np
import pytest

import annotate.cli as cli
from annotate.evaluation import CLIP_METRIC_KEYS
from stages.common.layout import Scene, read_scene, write_scene

STRECHA = "strecha_fountain_p11"
STEREO = "middlebury2014_motorcycle_stereo"


@pytest.fixture()
def main(monkeypatch: pytest.MonkeyPatch):
    """cli.main with the sub-commands that exist (others land separately) and the root logger restored."""
    present = tuple(c for c in cli.COMMANDS if importlib.util.find_spec(f"annotate.commands.{c}") is not None)
    monkeypatch.setattr(cli, "COMMANDS", present)
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    yield cli.main
    root.handlers[:] = handlers
    root.setLevel(level)


def _rot_x(deg: float) -> np.ndarray:
    c, s = math.cos(math.radians(deg)), math.sin(math.radians(deg))
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


@pytest.fixture()
def cases(main, shared_data: Path, tmp_path: Path) -> tuple[Path, Path]:
    """A GT folder with two converted cases and a prediction folder with a perturbed copy of each."""
    gt_root, pred_root = tmp_path / "gt", tmp_path / "pred"
    for name, fmt in ((STRECHA, "strecha"), (STEREO, "middlebury-stereo")):
        if not (shared_data / name).is_dir():
            pytest.skip(f"case {name} not found under {shared_data}")
        assert main(["-q", "gt", "convert", "--format", fmt, str(shared_data / name), str(gt_root / name)]) == 0

    gt = read_scene(gt_root / STRECHA, load_images=False)
    cams = gt.cam_from_worlds.copy()
    cams[3] = _rot_x(2.5) @ cams[3]  # frame 3 turned 2.5° about its own centre
    s, r_w, t_w = 0.2, _rot_x(40.0), np.array([1.0, 2.0, 3.0])  # plus a similarity of the whole world
    r = cams[:, :, :3] @ r_w.T
    cams = np.concatenate([r, (s * cams[:, :, 3] - r @ t_w)[:, :, None]], axis=2)
    write_scene(
        pred_root / "clip-a",  # named differently: found through the source named in its meta
        Scene(
            image_names=[f"{i:05d}.png" for i in range(len(gt))],
            cam_from_worlds=cams,
            intrinsics=gt.intrinsics,
            sources=[Path(n).with_suffix(".jpg").name for n in gt.sources],
            extra={"source": f"videos/{STRECHA}"},
        ),
    )

    st = read_scene(gt_root / STEREO, load_images=False)
    depths = 2.0 * st.depths  # left: twice the GT, invalid where the GT is; right: no GT, predicted anyway
    depths[1] = 3.0
    write_scene(
        pred_root / STEREO, Scene(st.image_names, st.cam_from_worlds, st.intrinsics, depths=depths, sources=st.sources)
    )
    return gt_root, pred_root


def test_eval_json_on_converted_cases(main, cases: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    gt_root, pred_root = cases
    capsys.readouterr()
    assert main(["-q", "eval", "--pred", str(pred_root), "--gt", str(gt_root), "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert [tuple(r) for r in rows] == [CLIP_METRIC_KEYS] * 2
    by_id = {r["clip_id"]: r for r in rows}
    assert set(by_id) == {"clip-a", STEREO}

    a = by_id["clip-a"]
    good = 45 / 55  # 11 frames, 55 pairs; the 10 touching frame 3 have error 2.5° (bin 2), the rest 0
    assert a["accepted"] is True and a["stage"] == "pred" and a["registered_fraction"] == 1.0
    assert a["auc3"] == pytest.approx(100 * (2 * good + 1) / 3, abs=1e-6)
    assert a["auc5"] == pytest.approx(100 * (2 * good + 3) / 5, abs=1e-6)
    assert a["auc30"] == pytest.approx(100 * (2 * good + 28) / 30, abs=1e-6)
    assert a["rra5"] == pytest.approx(100.0) and a["rta5"] == pytest.approx(100.0)
    assert a["delta125"] is None and a["absrel"] is None and a["valid_fraction"] is None
    assert a["focal_error_pct"] is None  # the prediction has no images, so no sizes to compare focal lengths at

    b = by_id[STEREO]
    assert b["auc3"] == pytest.approx(100.0) and b["registered_fraction"] == 1.0
    assert b["delta125"] == pytest.approx(100.0) and b["absrel"] == pytest.approx(0.0, abs=1e-6)
    assert b["valid_fraction"] == pytest.approx((343274 + 370500) / (2 * 370500))


def test_eval_table_clip_filter_and_errors(main, cases: tuple[Path, Path], capsys: pytest.CaptureFixture[str]) -> None:
    gt_root, pred_root = cases
    capsys.readouterr()
    assert main(["-q", "eval", "--pred", str(pred_root / STEREO), "--gt", str(gt_root), "--clip", STEREO]) == 0
    out = capsys.readouterr().out
    assert "AUC@30" in out and STEREO in out and "100.0" in out
    assert main(["-q", "eval", "--pred", str(pred_root), "--gt", str(gt_root), "--clip", "clip-a", "--json"]) == 0
    assert [json.loads(x)["clip_id"] for x in capsys.readouterr().out.splitlines()] == ["clip-a"]
    assert main(["-q", "eval", "--pred", str(pred_root), "--gt", str(gt_root), "--clip", "nope"]) == 2
    assert main(["-q", "eval", "--pred", str(gt_root / "missing"), "--gt", str(gt_root)]) == 2
    assert main(["-q", "eval", "--workdir", str(pred_root), "--gt", str(gt_root)]) == 2
    with pytest.raises(SystemExit):
        main(["eval", "--pred", str(pred_root), "--workdir", str(pred_root), "--gt", str(gt_root)])
    assert main(["-q", "gt", "convert", str(pred_root / "nothing"), str(gt_root / "x")]) == 2
    assert main(["-q", "gt", "detect", str(gt_root / STRECHA)]) == 0
    assert capsys.readouterr().out.strip() == "unified"
