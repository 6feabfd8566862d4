"""The masks stage through the runner: the motion backend against the synthetic suite's exact dynamic
masks, the gt backend's layout matching, prefilter rejections stopping the clip, and the artifacts."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from annotate.inputs import parse_list
from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select
from annotate.runner.driver import Driver
from annotate.synth.writer import synth_clip
from manifests.parquet_io import read_latest
from stages.masks.grounding_dino import boxes_to_mask, text_prompt

PRESETS = ("dynamic-people", "static-camera-dynamic", "static-orbit", "static-forward", "rotation-only")


@pytest.fixture(scope="session")
def masks_suite(tmp_path_factory) -> Path:
    out = tmp_path_factory.getbasetemp() / "synth_suite"  # shared with test_prefilter_heuristic
    for p in PRESETS:
        synth_clip(out, p)
    return out


def run(workdir: Path, sources: list[Path], stages: str, config: dict) -> dict[str, dict]:
    lst = workdir.parent / f"{workdir.name}.txt"
    lst.write_text("".join(f"{s}\n" for s in sources))
    pipeline = configured_pipeline(RunConfig(stages=config))
    Driver(pipeline, select(stages, pipeline), workdir, make_executor("local", 0)).run(parse_list(lst))
    return {Path(r["source"]).stem: r for r in read_latest(workdir, "masks").to_pylist()}


def score(workdir: Path, row: dict, gt_dir: Path) -> tuple[float, float, list[float]]:
    """(recall, precision, per-frame masked fractions) of a masks row against GT dynamic masks."""
    ingest = next(r for r in read_latest(workdir, "ingest").to_pylist() if r["clip_id"] == row["clip_id"])
    entries = json.loads((workdir / ingest["artifact_dir"] / "frames.json").read_text())
    sources = json.loads((gt_dir / "sources.json").read_text())
    tp = fp = fn = 0
    fractions = []
    for e in entries:
        m = cv2.imread(str(workdir / row["artifact_dir"] / "masks" / e["name"]), cv2.IMREAD_UNCHANGED)
        assert m.dtype == np.uint8 and m.shape == (e["height"], e["width"]) and set(np.unique(m)) <= {0, 255}
        g = cv2.imread(str(gt_dir / "dynamic_masks" / f"{sources.index(e['source']):05d}.png"), 0) > 127
        m = m > 0
        tp, fp, fn = tp + (m & g).sum(), fp + (m & ~g).sum(), fn + (~m & g).sum()
        fractions.append(float(m.mean()))
    return tp / max(tp + fn, 1), tp / max(tp + fp, 1), fractions


@pytest.mark.slow
def test_motion_masks_against_synthetic_gt(masks_suite, tmp_path):
    w = tmp_path / "w"
    rows = run(w, [masks_suite / "videos" / f"{p}.mp4" for p in PRESETS], "ingest,masks", {})
    for p in ("static-orbit", "static-forward", "rotation-only"):
        _, _, fr = score(w, rows[p], masks_suite / "gt" / p)
        assert rows[p]["status"] == "ok" and rows[p]["backend"] == "motion"
        assert np.mean(fr) < 0.02 and rows[p]["masked_fraction"] == pytest.approx(np.mean(fr), abs=1e-9), p
    rec, prec, fr = score(w, rows["static-camera-dynamic"], masks_suite / "gt" / "static-camera-dynamic")
    assert rec >= 0.5 and prec >= 0.35, (rec, prec)
    assert rows["static-camera-dynamic"]["masked_fraction_max"] == pytest.approx(max(fr), abs=1e-9)
    rec, prec, _ = score(w, rows["dynamic-people"], masks_suite / "gt" / "dynamic-people")
    assert prec >= 0.3 or rec < 0.1, (rec, prec)


@pytest.mark.slow
@pytest.mark.xfail(
    strict=True, reason="movers walking along the epipolar lines of a translating camera fool the geometric test"
)
def test_motion_masks_dynamic_people_acceptance(masks_suite, tmp_path):
    w = tmp_path / "w"
    rows = run(w, [masks_suite / "videos" / "dynamic-people.mp4"], "ingest,masks", {})
    rec, prec, _ = score(w, rows["dynamic-people"], masks_suite / "gt" / "dynamic-people")
    assert rec >= 0.9 and prec >= 0.6, (rec, prec)


def test_gt_backend_reproduces_gt_and_prefilter_rejection_stops_the_clip(masks_suite, tmp_path):
    w = tmp_path / "w"
    srcs = [masks_suite / "videos" / f"{p}.mp4" for p in ("dynamic-people", "static-orbit")]
    cfg = {"masks": {"backend": "gt", "gt_root": str(masks_suite / "gt")}}
    rows = run(w, srcs, "ingest,masks", cfg)
    rec, prec, _ = score(w, rows["dynamic-people"], masks_suite / "gt" / "dynamic-people")
    assert rec == 1.0 and prec == 1.0
    assert rows["dynamic-people"]["masked_fraction"] > 0.02 and rows["static-orbit"]["masked_fraction"] == 0.0
    # with prefilter in the run, a rejected clip gets no masks row; an accepted one does
    w2 = tmp_path / "w2"
    srcs = [masks_suite / "videos" / f"{p}.mp4" for p in ("rotation-only", "static-orbit")]
    rows = run(w2, srcs, "ingest,prefilter,masks", {"masks": {"backend": "gt", "gt_root": str(masks_suite / "gt")}})
    assert rows["static-orbit"]["status"] == "ok"
    assert "rotation-only" not in rows or rows["rotation-only"]["status"] != "ok"


def test_gt_backend_missing_gt_is_a_failed_row(masks_suite, tmp_path):
    rows = run(tmp_path / "w", [masks_suite / "videos" / "static-orbit.mp4"], "ingest,masks",
               {"masks": {"backend": "gt", "gt_root": str(tmp_path / "nowhere")}})  # fmt: skip
    assert rows["static-orbit"]["status"] == "failed" and rows["static-orbit"]["error_type"] == "MissingGroundTruth"


def test_boxes_to_mask_and_prompt():
    m = boxes_to_mask(np.array([[1.2, 2.0, 4.0, 5.5], [-3, -3, 1, 1]]), (8, 10))
    assert m.sum() == 3 * 4 + 1 and m[2:6, 1:4].all() and m[0, 0]
    assert text_prompt(("Person", "car")) == "person. car."


def test_grounding_dino_without_weights_is_a_clear_failed_row(tmp_path):
    from runner_helpers import make_image_folder

    folder = make_image_folder(tmp_path / "clip", n=3)
    cfg = {"masks": {"backend": "grounding_dino", "gdino_model": str(tmp_path / "none")}}
    row = run(tmp_path / "w", [folder], "ingest,masks", cfg)["clip"]
    assert row["status"] == "failed" and row["error_type"] == "DetectorUnavailable" and "gdino_model" in row["error"]


@pytest.fixture(scope="module")
def tiny_gdino(tmp_path_factory) -> Path:
    """A randomly initialised Grounding DINO (tiny Swin + 1-layer BERT, vocabulary of the prompt words)
    saved locally: exercises the loading and box-to-mask code path, not detection quality."""
    transformers = pytest.importorskip("transformers")
    from stages.masks.grounding_dino import CATEGORIES

    out = tmp_path_factory.mktemp("tiny_gdino")
    vocab = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", ".", *sorted(set(CATEGORIES))]
    (out / "vocab.txt").write_text("\n".join(vocab) + "\n")
    tok = transformers.BertTokenizerFast(vocab_file=str(out / "vocab.txt"))
    images = transformers.GroundingDinoImageProcessorPil(size={"shortest_edge": 64, "longest_edge": 96})
    swin = transformers.SwinConfig(
        embed_dim=16, depths=[1, 1], num_heads=[1, 1], window_size=4, image_size=64,
        out_features=["stage1", "stage2"], out_indices=[1, 2],
    )  # fmt: skip
    bert = transformers.BertConfig(
        vocab_size=len(vocab), hidden_size=32, num_hidden_layers=1, num_attention_heads=2, intermediate_size=64,
        max_position_embeddings=64,
    )  # fmt: skip
    cfg = transformers.GroundingDinoConfig(
        backbone_config=swin, text_config=bert, d_model=32, encoder_layers=1, decoder_layers=2, encoder_ffn_dim=64,
        decoder_ffn_dim=64, encoder_attention_heads=2, decoder_attention_heads=2, num_queries=10, num_feature_levels=2,
        encoder_n_points=1, decoder_n_points=1, max_text_len=64, use_timm_backbone=False, use_pretrained_backbone=False,
    )  # fmt: skip
    transformers.set_seed(0)
    transformers.GroundingDinoForObjectDetection(cfg).save_pretrained(out)
    transformers.GroundingDinoProcessor(image_processor=images, tokenizer=tok).save_pretrained(out)
    return out


def test_grounding_dino_tiny_model_code_path(tiny_gdino, tmp_path, monkeypatch):
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")
    from runner_helpers import make_image_folder

    from stages.masks.grounding_dino import GroundingDino

    folder = make_image_folder(tmp_path / "clip", n=3, size=(80, 60))
    cfg = {"masks": {"backend": "grounding_dino", "gdino_model": str(tiny_gdino), "gdino_box_threshold": 0.0,
                     "gdino_text_threshold": 0.0}}  # fmt: skip
    rows = run(tmp_path / "w", [folder], "ingest,masks", cfg)
    row = rows["clip"]
    assert row["status"] == "ok", row["error"]
    assert row["n_people_boxes"] == 3 * 10  # every query of the 10 kept at threshold 0
    det = GroundingDino.load(str(tiny_gdino), device="cpu", box_threshold=0.0, text_threshold=0.0)
    first = cv2.cvtColor(cv2.imread(str(sorted(folder.glob("*.png"))[0])), cv2.COLOR_BGR2RGB)
    expected = boxes_to_mask(det.boxes(first), first.shape[:2])
    got = cv2.imread(str(tmp_path / "w" / row["artifact_dir"] / "masks" / "00000.png"), cv2.IMREAD_UNCHANGED) > 0
    assert got.shape == (60, 80) and (got == expected).mean() > 0.999
