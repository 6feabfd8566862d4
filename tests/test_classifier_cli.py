"""``annotate classifier train / eval / labels / review`` on a workdir whose quality manifest holds the
features of corrupted synthetic clips."""

from __future__ import annotations

import csv
import datetime as dt
import html.parser
import json
import math
from pathlib import Path

import numpy as np
import pytest

from annotate.cli import main
from annotate.evaluation.evaluate import ClipMetrics
from annotate.evaluation.workdir import ClipOutcome
from annotate.synth.clip import render_preset
from classifiers.corpus import BaseClip, build_corpus
from manifests.parquet_io import write_part
from stages.common.layout import Scene, write_scene
from stages.quality.schema import QUALITY_FEATURES


def quality_row(clip_id: str, features: dict, kind: str, scene_dir: str | None = None, good: bool = True) -> dict:
    row = {
        "schema_version": 1,
        "clip_id": clip_id,
        "stage": "quality",
        "stage_version": 1,
        "config_hash": "0" * 16,
        "source": f"videos/{clip_id}.mp4",
        "status": "ok" if good else "rejected",
        "reason": None if good else "field of view 150 deg outside [30.0, 120.0]",
        "started_at": dt.datetime(2026, 1, 1, tzinfo=dt.UTC),
        "seconds": 0.1,
        "host": "test",
        "artifact_dir": None,
        "feature_schema_version": 1,
        "scene_kind": kind,
        "classifier": "none",
        "scene_dir": scene_dir,
        "accept": good,
    }
    row.update({n: (None if math.isnan(features[n]) else features[n]) for n in QUALITY_FEATURES})
    return row


@pytest.fixture(scope="module")
def workdir(tmp_path_factory):
    """160 clips (static and dynamic) in a quality manifest, and labels.csv with a train/test split."""
    root = tmp_path_factory.mktemp("wd")
    bases = []
    for preset, kind in (("static-orbit", "static"), ("static-wide", "static"), ("dynamic-people", "dynamic")):
        s = render_preset(preset, seed=2, n_frames=12, size=(64, 48)).to_scene()
        masks = None if kind == "static" else ~s.dynamic_masks
        bases.append(BaseClip(preset, s.cam_from_worlds, s.intrinsics, s.depths, masks, True, kind))
    corpus = build_corpus(bases, n=160, seed=3)
    rows = [
        quality_row(f"clip{i:04d}", f, k) for i, (f, k) in enumerate(zip(corpus.features, corpus.kinds, strict=True))
    ]
    write_part(root, "quality", rows)
    rng = np.random.default_rng(0)
    with open(root / "labels.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["clip_id", "label", "split"])
        for i, y in enumerate(corpus.y):
            w.writerow([f"clip{i:04d}", "good" if y else "bad", "test" if rng.random() < 0.25 else "train"])
    return root


def test_train_then_eval(workdir, tmp_path, capsys):
    out = tmp_path / "model"
    argv = ["classifier", "train", str(workdir / "labels.csv"), "-w", str(workdir), "--out", str(out)]
    assert main([*argv, "--folds", "3", "--trees", "60", "--target-precision", "0.9", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary) == {"static", "dynamic"}
    for kind, rep in summary.items():
        assert rep["metrics"]["ensemble"]["roc_auc"] >= 0.9, kind
    assert (out / "model.json").is_file() and (out / "dynamic" / "catboost.cbm").is_file()
    assert main(["classifier", "eval", str(out), str(workdir / "labels.csv"), "-w", str(workdir), "--json"]) == 0
    ev = json.loads(capsys.readouterr().out)
    assert sum(m["n"] for m in ev.values()) < 80  # only the test split
    for m in ev.values():
        assert m["roc_auc"] >= 0.85 and 0.0 <= m["precision"] <= 1.0
    meta = json.loads((out / "model.json").read_text())
    meta["feature_schema"]["version"] = 99
    (out / "model.json").write_text(json.dumps(meta))
    assert main(["classifier", "eval", str(out), str(workdir / "labels.csv"), "-w", str(workdir)]) == 2


def test_bad_labels_and_missing_quality_rows(workdir, tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("clip_id,label\nclip0000,maybe\n")
    argv = ["classifier", "train", str(bad), "-w", str(workdir), "--out", str(tmp_path / "m")]
    assert main(argv) == 2
    (tmp_path / "empty" / "manifests").mkdir(parents=True)
    argv = ["classifier", "train", str(workdir / "labels.csv"), "-w", str(tmp_path / "empty"), "--out", "x"]
    assert main(argv) == 2


def _metrics(clip_id: str, auc3: float | None, delta: float | None) -> ClipMetrics:
    return ClipMetrics(clip_id, True, "consistency", auc3, None, None, None, None, None, 1.0, delta, None, None)


def test_labels_from_gt(tmp_path, monkeypatch):
    results = [
        (ClipOutcome("a", "videos/a.mp4", True, "quality", None, None, None), _metrics("a", 92.0, 99.5)),
        (ClipOutcome("b", "videos/b.mp4", True, "quality", None, None, None), _metrics("b", 92.0, 95.0)),
        (ClipOutcome("c", "videos/c.mp4", True, "sfm", None, None, None), _metrics("c", 40.0, None)),
        (ClipOutcome("d", "videos/d.mp4", True, "sfm", None, None, None), _metrics("d", 85.0, None)),
        (ClipOutcome("e", "videos/e.mp4", True, "sfm", None, None, None), _metrics("e", None, None)),
    ]
    monkeypatch.setattr("annotate.evaluation.workdir.evaluate_workdir", lambda w, g: results)
    out = tmp_path / "labels.csv"
    argv = ["classifier", "labels", "--from-gt", "gt", "-w", "wd", "--out", str(out), "--auc3-min", "80"]
    assert main(argv) == 0
    rows = list(csv.DictReader(out.open()))
    assert {r["clip_id"]: int(r["label"]) for r in rows} == {"a": 1, "b": 0, "c": 0, "d": 1}


class _Page(html.parser.HTMLParser):
    VOID = frozenset({"img", "input", "meta", "br", "circle", "line", "rect", "polyline"})

    def __init__(self) -> None:
        super().__init__()
        self.stack: list[str] = []
        self.srcs: list[str] = []
        self.counts: dict[str, int] = {}

    def handle_starttag(self, tag, attrs):
        self.counts[tag] = self.counts.get(tag, 0) + 1
        if tag == "img":
            self.srcs.append(dict(attrs)["src"])
        if tag not in self.VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if tag in self.VOID:
            return
        assert self.stack and self.stack[-1] == tag, (tag, self.stack[-3:])
        self.stack.pop()


def test_review_page_renders(tmp_path):
    wd = tmp_path / "wd"
    rows = []
    for i, preset in enumerate(("static-orbit", "rotation-only", "dynamic-people")):
        s = render_preset(preset, seed=0, n_frames=8, size=(64, 48)).to_scene()
        d = f"clips/c{i}/consistency-0/scene"
        write_scene(wd / d, Scene(s.image_names, s.cam_from_worlds, s.intrinsics, s.images, s.depths, s.depths > 0))
        feats = dict.fromkeys(QUALITY_FEATURES, 0.5)
        rows.append(quality_row(f"c{i}", feats, "static", d, good=i != 1))
    write_part(wd, "quality", rows)
    out = tmp_path / "review" / "review.html"
    out.parent.mkdir()
    assert main(["classifier", "review", str(wd), "--out", str(out)]) == 0
    page = _Page()
    page.feed(out.read_text())
    page.close()
    assert page.stack == []  # every element closed
    assert page.counts["section"] == 3 and page.counts["svg"] == 3 * 2 and page.counts["input"] == 6  # top, side
    assert len(page.srcs) == 3 * (1 + 6 + 2)  # index card, 6 thumbnails (8 frames), depth and mask previews per clip
    for src in page.srcs:
        assert not Path(src).is_absolute() and (out.parent / src).is_file(), src
    assert "field of view 150 deg" in out.read_text()
