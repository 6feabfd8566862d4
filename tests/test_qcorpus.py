"""The quality-classifier corpus: its plan, the GT label rule, real-case inputs, a real (tiny) build through
the pipeline that resumes, and ``annotate classifier fit`` on a corpus table."""

from __future__ import annotations

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from annotate.evaluation.evaluate import ClipMetrics
from annotate.qcorpus.build import build_corpus, lenient_candidate
from annotate.qcorpus.inputs import materialise
from annotate.qcorpus.label import LabelRule
from annotate.qcorpus.plan import REAL_CASES, CorpusPlan, corpus_presets, plan_items
from annotate.qcorpus.table import read_corpus, write_corpus
from annotate.synth.presets import PRESET_NAMES
from classifiers.features import FEATURE_SCHEMA
from classifiers.io import load_model
from stages.common.layout import read_scene


def test_plan_covers_every_source_and_extends_by_prefix():
    plan = plan_items(CorpusPlan(per_preset=8))
    sources = {i.source for i in plan}
    assert set(PRESET_NAMES) <= sources and set(REAL_CASES) <= sources
    assert {i.kind for i in plan if i.source.startswith("dynamic-")} == {"dynamic"}
    names = [i.name for i in plan]
    assert len(set(names)) == len(names)
    assert plan == plan_items(CorpusPlan(per_preset=8))  # deterministic
    longer = plan_items(CorpusPlan(per_preset=12))
    assert longer[: len(plan)] == plan  # a larger plan only appends
    synth = [i for i in plan if not i.real]
    small = [i for i in synth if "-L" not in i.name]
    assert {i.n_frames for i in small} <= {8, 10, 12} and {i.size for i in small} <= set(CorpusPlan().sizes)
    long = [i for i in synth if "-L" in i.name]  # make run's size: 16-24 frames at up to 320x240
    assert (
        len(long) >= 2 * 14 and {i.n_frames for i in long} <= {16, 20, 24} and max(i.size for i in long) == (320, 240)
    )
    lossy = np.mean([i.crf > 0 for i in synth])
    assert 0.3 < lossy < 0.7
    # one group per render seed; the real cases' subsets share their case's group
    assert all(i.group == f"{i.source}/{i.seed}" for i in synth)
    assert {i.group for i in plan if i.real} == {i.source for i in plan if i.real}
    assert set(corpus_presets()) - set(PRESET_NAMES) == {
        "dynamic-orbit", "dynamic-forward", "shot-cut-people", "fast-pan-people",
    }  # fmt: skip


def _metrics(auc3, auc30, delta):
    return ClipMetrics("c", True, "quality", auc3, None, auc30, None, None, None, 1.0, delta, None, None)


def test_label_rule():
    rule = LabelRule()
    assert rule.good(_metrics(61.0, 95.5, 99.2)) is True
    assert rule.good(_metrics(61.0, 95.5, None)) is True  # no GT depth: cameras decide
    assert rule.good(_metrics(59.0, 99.0, 99.9)) is False
    assert rule.good(_metrics(90.0, 94.0, 99.9)) is False
    assert rule.good(_metrics(90.0, 99.0, 98.5)) is False
    assert rule.good(_metrics(None, None, 99.9)) is None


def test_real_inputs_link_frames_calibration_and_gt(shared_data, tmp_path):
    items = {i.source: i for i in plan_items(CorpusPlan(per_preset=0))}
    kitti = items["kitti_odometry_seq_a"]
    folder = materialise(tmp_path, kitti, shared_data)
    images = sorted(p.name for p in folder.iterdir())
    assert len(images) == kitti.n_frames == 10
    assert (folder.parent / "calib.txt").is_file()  # KITTI's calibration sits beside its image folder
    gt = read_scene(tmp_path / "gt" / kitti.name, load_images=False)
    assert len(gt) == 51 and gt.image_names[kitti.frames[1]].split(".")[0] == images[1].split(".")[0]
    moto = materialise(tmp_path, items["middlebury2014_motorcycle_stereo"], shared_data)
    assert (moto / "calib.txt").is_file() and len([p for p in moto.iterdir() if p.suffix == ".png"]) == 2
    assert materialise(tmp_path, kitti, shared_data) == folder  # idempotent


@pytest.mark.slow
def test_build_runs_the_pipeline_labels_and_resumes(tmp_path):
    """Two small synthetic clips through ingest..quality: one row each with where it stopped, GT accuracy and
    a label consistent with the rule; the clip a check stopped runs again in the lenient variant; a rerun runs
    nothing and keeps the table."""
    plan = CorpusPlan(
        per_preset=1, presets=("static-orbit", "rotation-only"), real=False, sizes=((128, 96),), long_per_preset=0
    )
    lines = []
    s = build_corpus(tmp_path, plan, tmp_path, workers=0, batch=2, report=lines.append)
    rows = {(r["name"], r["variant"]): r for r in read_corpus(tmp_path / "corpus.parquet")}
    default = {n for n, v in rows if v == "default"}
    assert default == {"static-orbit-000", "rotation-only-000"} and s.clips == 2
    # rotation only: sfm's homography check stops it before mapping, so it has no features by default
    rot = rows[("rotation-only-000", "default")]
    assert rot["stage"] == "sfm" and rot["status"] == "rejected" and rot["has_features"] is False
    lenient = {n for n, v in rows if v == "lenient"}
    assert "rotation-only-000" in lenient and lenient <= default
    assert lenient == {n for (n, v), r in rows.items() if v == "default" and lenient_candidate(r)}
    assert s.ran == s.rows == len(rows) and len(lines) == 2
    rule = LabelRule()
    for r in rows.values():
        assert r["clip_id"] and r["stage"] in ("ingest", "masks", "matches", "sfm", "mvs", "consistency", "quality")
        assert r["seconds"] > 0 and not r["augmented"]
        if r["auc30"] is not None:
            assert 0.0 <= r["auc3"] <= r["auc30"] <= 100.0
        if r["has_features"]:
            assert not math.isnan(r["n_points"])
            good = rule.good(_metrics(r["auc3"], r["auc30"], r["delta125"]))
            assert r["gt_good"] is good
            assert r["label"] == (int(good) if r["stage"] == "quality" else 0)
        else:
            assert r["label"] is None
    # the lenient variant maps the pure rotation: the clip gets a reconstruction, far from its GT
    assert rows[("rotation-only-000", "lenient")]["stage"] != "ingest"
    again = build_corpus(tmp_path, plan, tmp_path, workers=0, batch=2, report=lines.append)
    assert again.ran == 0 and again.kept == len(rows) and len(lines) == 2
    assert {(r["name"], r["variant"]) for r in read_corpus(tmp_path / "corpus.parquet")} == set(rows)


def _table_rows(n: int = 80, seed: int = 0) -> list[dict]:
    """Corpus rows whose label is feature 'parallax_median_deg' > 5, over two sources."""
    rng = np.random.default_rng(seed)
    rows = []
    for i in range(n):
        f = {
            name: float(v)
            for name, v in zip(FEATURE_SCHEMA.names, rng.normal(size=len(FEATURE_SCHEMA.names)), strict=True)
        }
        f["parallax_median_deg"] = float(rng.uniform(0, 10))
        good = f["parallax_median_deg"] > 5
        rows.append({
            "name": f"c{i}", "source": f"s{i % 2}", "group": f"g{i // 2}", "kind": "static" if i % 3 else "dynamic",
            "seed": i, "n_frames": 10, "width": 64, "height": 48, "crf": 0, "augmented": False, "variant": "default",
            "clip_id": f"id{i}",
            "stage": "quality" if i % 5 else "sfm", "status": "ok", "has_features": True, "rules_accept": True,
            "auc3": 80.0 if good else 20.0, "auc30": 98.0, "delta125": None, "gt_good": good,
            "label": int(good) if i % 5 else 0, "seconds": 1.0, **f,
        })  # fmt: skip
    return rows


@pytest.mark.slow
def test_fit_cli_writes_model_card_and_table(tmp_path):
    corpus = write_corpus(tmp_path / "corpus.parquet", _table_rows())
    doc = tmp_path / "bench.md"
    doc.write_text("# B\n\n<!-- quality-loso:begin -->\nold\n<!-- quality-loso:end -->\n\ntail\n")
    out = tmp_path / "model"
    cmd = [sys.executable, "-m", "annotate", "classifier", "fit", str(corpus), "--out", str(out), "--trees", "20",
           "--folds", "2", "--target-precision", "0.9", "--doc", str(doc), "--json"]  # fmt: skip
    res = subprocess.run(cmd, capture_output=True, text=True, check=True)
    summary = json.loads(res.stdout.strip().splitlines()[-1])
    rows = _table_rows()
    assert summary["counts"]["clips"] == 80 and summary["counts"]["all"]["bad"] == sum(r["label"] == 0 for r in rows)
    assert list(summary["loso"]) == ["default"]  # a table of one variant
    assert [r["source"] for r in summary["loso"]["default"]["sources"]] == ["s0", "s1"]
    total = summary["loso"]["default"]["total"]
    assert total["n"] == 64 and total["precision"] > 0.85 and total["recall"] > 0.5
    model = load_model(out)
    assert set(model.ensembles) == {"static", "dynamic"}
    card = (out / "model_card.md").read_text()
    assert "80 clips" in card and "Leave-one-source-out" in card and "`s1`" in card
    text = doc.read_text()
    assert "\nold\n" not in text and "| **all** | 64 |" in text and text.endswith("<!-- quality-loso:end -->\n\ntail\n")
    assert f"<!-- quality-loso:begin -->\nCommand: `annotate classifier fit {corpus} --out {out}" in text


def test_perturbed_copies_are_marked_augmentation(tmp_path):
    from annotate.qcorpus.augment import add_perturbed
    from annotate.synth.clip import render_preset
    from stages.common.layout import write_scene

    clip = render_preset("static-orbit", seed=3, n_frames=8, size=(48, 36))
    write_scene(tmp_path / "gt" / "orbit", clip.to_scene())
    row = {**_table_rows(1)[0], "name": "orbit", "source": "static-orbit", "group": "static-orbit/3"}
    write_corpus(tmp_path / "corpus.parquet", [row])
    assert add_perturbed(tmp_path, 6) == 6
    rows = read_corpus(tmp_path / "corpus.parquet")
    copies = [r for r in rows if r["augmented"]]
    assert len(rows) == 7 and len(copies) == 6
    assert {r["group"] for r in copies} == {"static-orbit/3"} and {r["label"] for r in copies} <= {0, 1}
    assert all(math.isnan(r["sfm_reproj_error"]) and not math.isnan(r["smooth_rot"]) for r in copies)
    assert add_perturbed(tmp_path, 2) == 2 and len(read_corpus(tmp_path / "corpus.parquet")) == 3  # replaced
