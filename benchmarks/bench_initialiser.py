"""The sfm initialiser: stand-in initialisers on the clips geometry alone cannot decide, a trained network on
the synthetic suite, and the network's cost per frame.

    python benchmarks/bench_initialiser.py stand-in [--work DIR] [--seeds 3]
    python benchmarks/bench_initialiser.py suite --weights RUN_OR_CHECKPOINT [--pixel-area 12288] [--work DIR]
    python benchmarks/bench_initialiser.py cost [--frames 8] [--archs tiny,vggt-1b]

``stand-in``: static-forward and static-wide (seeds 0..seeds-1) and KITTI sequence a without its calib.txt,
each mapped without an initialiser, with a good stand-in (GT cameras, focal ±3 %, rotations 1°, translation
directions 2°) and with a bad one (focal 30 %, rotations 10°). ``suite``: the synthetic suite of ``make run``
through ingest → sfm without an initialiser and with ``sfm.initialiser = "vggt"`` on the given weights
(init auto): yield and camera accuracy side by side. ``cost``: seconds per frame of one forward pass of
random-weight models at 518 px width (VGGT) or 518×392 pixels (VGGT-Ω). ``--doc PATH``: the table goes
into section ``initialiser-stand-in``, ``initialiser-suite`` or ``initialiser-cost`` of PATH.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from annotate import benchdoc

GOOD = (3.0, 1.0, 2.0)
BAD = (30.0, 10.0, 0.0)
SHARED = Path("../shared/data").resolve()


def run(workdir: Path, sources: list[Path], stages: str, configs: dict) -> list[dict]:
    """The latest sfm row of each clip after running ``stages`` (upstream artifacts reused)."""
    from annotate.inputs import parse_list
    from annotate.pipeline import RunConfig, configured_pipeline, make_executor, select
    from annotate.runner.driver import Driver
    from manifests.parquet_io import read_latest

    workdir.mkdir(parents=True, exist_ok=True)
    lst = workdir / "inputs.txt"
    lst.write_text("".join(f"{s}\n" for s in sources))
    from annotate.runner.driver import resolve_dependencies

    pipeline = configured_pipeline(RunConfig(stages=configs))
    selected = select(stages, pipeline)
    Driver(pipeline, selected, workdir, make_executor("local", 0)).run(parse_list(lst))
    _, hashes = resolve_dependencies({k: v for k, v in pipeline.items() if k in selected}, selected)
    return [r for r in read_latest(workdir, "sfm").to_pylist() if r["config_hash"] == hashes["sfm"]]


def score(workdir: Path, row: dict, gt) -> dict:
    from annotate.evaluation import evaluate_scene
    from stages.common.layout import read_scene

    frames = json.loads(next((workdir / "clips" / row["clip_id"]).glob("ingest-*/frames.json")).read_text())
    pred = read_scene(workdir / row["artifact_dir"] / "scene", load_images=False)
    m = evaluate_scene(pred, gt, universe=[f["source"] for f in frames])
    return {"auc3": m.auc3, "auc30": m.auc30, "focal": m.focal_error_pct}


def _line(case: str, label: str, row: dict, s: dict | None) -> str:
    verdict = row["status"] if row["status"] != "rejected" else f"rejected: {row['failed_check']}"
    fig = "| - | - | - |" if s is None else f"| {s['auc3']:.1f} | {s['auc30']:.1f} | {s['focal']:.1f} |"
    return f"| {case} | {label} | {verdict} | {row.get('init_reason') or '-'} | {row.get('focal_source') or '-'} {fig}"


def stand_in(args: argparse.Namespace) -> list[str]:
    from annotate.gt import ReaderOptions, read_gt
    from annotate.synth.writer import synth_clip
    from stages.common.layout import read_scene, write_scene

    cases = []
    for name in ("static-forward", "static-wide"):
        for seed in range(args.seeds):
            root = args.work / "synth" / f"{name}-{seed}"
            synth_clip(root, name, seed=seed)
            gt = read_scene(root / "gt" / name, load_images=False, load_depths=False)
            cases.append((f"{name} seed {seed}", root / "videos" / f"{name}.mp4", root / "gt", gt, {}))
    kitti = SHARED / "kitti_odometry_seq_a"
    if kitti.is_dir():
        gt = read_gt(kitti, options=ReaderOptions(load_images=False))
        write_scene(args.work / "kitti-ref" / "image_l", gt)
        cases.append(
            ("KITTI a, no calib.txt", kitti / "image_l", args.work / "kitti-ref", gt, {"intrinsics": "estimate"})
        )
    lines = ["| clip | initialiser | verdict | why it ran | focal from | AUC@3 | AUC@30 | focal error % |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    print("\n".join(lines))
    worst_accepted = 100.0
    for case, source, ref, gt, extra in cases:
        w = args.work / "runs" / case.replace(" ", "_").replace(",", "").replace(".", "")
        for label, noise in (("none", None), ("good stand-in", GOOD), ("bad stand-in", BAD)):
            sfm = dict(extra)
            if noise is not None:
                sfm.update(initialiser="reference", reference_root=str(ref), reference_noise=list(noise))
            (row,) = run(w, [source], "ingest,matches,sfm", {"sfm": sfm})
            s = score(w, row, gt) if row["status"] == "ok" else None
            if s is not None:
                worst_accepted = min(worst_accepted, s["auc30"])
            lines.append(_line(case, label, row, s))
            print(lines[-1], flush=True)
    lines.append(f"\nLowest AUC@30 of an accepted clip: {worst_accepted:.1f}.")
    print(lines[-1])
    return lines


def suite(args: argparse.Namespace) -> list[str]:
    import subprocess

    from stages.common.layout import read_scene

    sample = args.work / "sample"
    if not (sample / "videos.txt").is_file():
        subprocess.run([sys.executable, "-m", "annotate.cli", "synth", str(sample), "--suite"], check=True)
    sources = [Path(line) for line in (sample / "videos.txt").read_text().split() if line]
    sources = [s if s.is_absolute() else sample / s for s in sources]
    stages = "ingest,prefilter,masks,matches,sfm"
    base = {"ingest": {"max_frames": 24}}
    vggt = {
        "initialiser": "vggt",
        "initialiser_weights": str(args.weights),
        "initialiser_pixel_area": args.pixel_area,
    }
    results = {}
    for label, sfm in (("no initialiser", {}), (f"vggt: {args.weights.name}", vggt)):
        t = time.perf_counter()
        rows = run(args.work / "suite", sources, stages, {**base, "sfm": sfm})
        seconds = time.perf_counter() - t
        accepted = [r for r in rows if r["status"] == "ok"]
        scores = []
        for r in accepted:
            name = Path(r["source"]).stem
            gt = read_scene(sample / "gt" / name, load_images=False, load_depths=False)
            scores.append(score(args.work / "suite", r, gt))
        used = sum(r.get("init_reason") is not None for r in rows)
        results[label] = (len(rows), len(accepted), used, scores, seconds)
    lines = ["| sfm | clips reaching sfm | accepted | initialiser used | mean AUC@3 | mean AUC@30 | lowest AUC@30 |",
             "|---|---|---|---|---|---|---|"]  # fmt: skip
    for label, (n, k, used, scores, _) in results.items():
        a3 = np.mean([s["auc3"] for s in scores]) if scores else float("nan")
        a30 = [s["auc30"] for s in scores]
        low = min(a30) if a30 else float("nan")
        lines.append(
            f"| {label} | {n} | {k} | {used} | {a3:.1f} | {np.mean(a30) if a30 else float('nan'):.1f} | {low:.1f} |"
        )
    print("\n".join(lines))
    return lines


def cost(args: argparse.Namespace) -> list[str]:
    import torch

    from annotate.trainer.camera_predictor import CameraPredictor
    from annotate.trainer.model.vggt import VGGT
    from annotate.trainer.model.vggt_omega import VGGTOmega, preset

    frames = [np.random.default_rng(i).integers(0, 255, (392, 518, 3), dtype=np.uint8) for i in range(args.frames)]
    device = "cuda" if torch.cuda.is_available() else "cpu"
    lines = ["| model | frames | device | threads | seconds per frame |", "|---|---|---|---|---|"]
    print("\n".join(lines))
    for arch in args.archs.split(","):
        torch.manual_seed(0)
        model = VGGT() if arch == "vggt-1b" else VGGTOmega(preset(arch))
        kind = "vggt" if arch == "vggt-1b" else "vggt-omega"
        predictor = CameraPredictor(model, kind, device)
        predictor.predict(frames[:2])  # warm-up
        t = time.perf_counter()
        predictor.predict(frames)
        if device == "cuda":
            torch.cuda.synchronize()
        per = (time.perf_counter() - t) / len(frames)
        lines.append(f"| {arch} | {len(frames)} | {device} | {torch.get_num_threads()} | {per:.2f} |")
        print(lines[-1], flush=True)
        del model, predictor
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="what", required=True)
    a = sub.add_parser("stand-in")
    a.add_argument("--work", type=Path, default=Path("bench-out/initialiser"))
    a.add_argument("--seeds", type=int, default=3)
    b = sub.add_parser("suite")
    b.add_argument("--weights", type=Path, required=True)
    b.add_argument("--pixel-area", type=int, default=96 * 128)
    b.add_argument("--work", type=Path, default=Path("bench-out/initialiser"))
    c = sub.add_parser("cost")
    c.add_argument("--frames", type=int, default=8)
    c.add_argument("--archs", default="tiny,vggt-1b")
    for p in (a, b, c):
        benchdoc.add_argument(p)
    args = parser.parse_args()
    info = benchdoc.capture(doc=args.doc)
    lines = {"stand-in": stand_in, "suite": suite, "cost": cost}[args.what](args)
    benchdoc.write(args.doc, SECTIONS[args.what], info, NOTES[args.what], "\n".join(lines))


SECTIONS = {"stand-in": "initialiser-stand-in", "suite": "initialiser-suite", "cost": "initialiser-cost"}
NOTES = {
    "stand-in": "Good stand-in: GT cameras with focal ±3 %, rotations 1°, translation directions 2°; bad: focal 30 %, "
    'rotations 10°. KITTI runs with `sfm.intrinsics = "estimate"`.',
    "suite": 'The `make run` suite through ingest → sfm, without an initialiser and with `sfm.initialiser = "vggt"`.',
    "cost": "One forward pass of the cameras-only path (aggregator and camera head) on random weights; VGGT at 518 px "
    "wide, VGGT-Ω at 518 × 392 pixels.",
}


if __name__ == "__main__":
    main()
