"""Train the `tiny` VGGT-Ω for a fixed CPU budget on synthetic scenes (plus scenes the pipeline exported) and
score it on held-out scenes with `annotate eval`, beside the untrained model and a constant predictor.

    python benchmarks/bench_trainer.py [--budget-min 30 | --steps 3000] [--seeds 25] [--heldout 3]
        [--export sample/work/export] [--focal-spread 1.414] [--doc PATH]

Training scenes: every static and dynamic preset of `annotate synth` at seeds 0..seeds-1 (9 presets x seeds
scenes, 8 frames at 128x96); held-out scenes: the same presets at seeds 1000.. (other worlds). Each scene's
lens has the preset's focal length times a factor drawn log-uniformly from [1/spread, spread] for its seed
and preset (a zoom keeps its ratio), so the focal length is something to infer from the images; spread 1
renders the presets' own lenses. The constant predictor puts every camera at identity rotation and the
origin (translation direction undefined, so its AUC is that of identity rotations), the median training
focal length, and depth 1 everywhere. ``--doc``: the table goes into section ``trainer`` of PATH.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import subprocess
import sys
import time
import zlib
from pathlib import Path

import numpy as np

from annotate import benchdoc
from annotate.synth.clip import render_preset
from annotate.synth.presets import Preset, get_preset
from annotate.synth.trajectories import Lens
from annotate.synth.writer import clip_paths, is_complete, write_clip
from annotate.trainer.batches import open_root
from stages.common.layout import Scene, read_scene, write_scene

PRESETS = (
    "static-orbit", "static-forward", "static-wide", "rotation-only", "zoom", "dynamic-people",
    "static-camera-dynamic", "textureless", "repetitive",
)  # fmt: skip
SIZE = (128, 96)
FRAMES = 8


def focal_factor(seed: int, name: str, spread: float) -> float:
    """The lens factor of one scene: log-uniform in [1/spread, spread], a function of (seed, preset)."""
    rng = np.random.default_rng([seed, zlib.crc32(name.encode())])
    return float(spread ** rng.uniform(-1.0, 1.0))


def with_focal(p: Preset, factor: float) -> Preset:
    """``p`` with every shot's focal length times ``factor`` (same name, so the same worlds and paths)."""

    def hfov(deg: float) -> float:
        return math.degrees(2 * math.atan(math.tan(math.radians(deg) / 2) / factor))

    shots = tuple(dataclasses.replace(s, lens=Lens(hfov(s.lens.hfov0_deg), hfov(s.lens.hfov1_deg))) for s in p.shots)
    return dataclasses.replace(p, shots=shots)


def _has_focal(out: Path, name: str, fx: float) -> bool:
    """A complete clip whose first frame has focal length ``fx`` pixels (to 1e-6)."""
    if not is_complete(out, name):
        return False
    gt = read_scene(clip_paths(out, name).gt, load_images=False)
    return abs(float(gt.intrinsics[0, 0, 0]) - fx) < 1e-6 * fx


def render(root: Path, seeds: range, spread: float) -> list[Path]:
    """One folder ``root/seed-NNNN`` of the presets per seed; clips already there with the same lens are kept."""
    roots = []
    for seed in seeds:
        out = root / f"seed-{seed:04d}"
        for name in PRESETS:
            p = with_focal(get_preset(name), focal_factor(seed, name, spread))
            fx = float(p.shots[0].lens.intrinsics(0.0, *SIZE)[0, 0])
            if not _has_focal(out, name, fx):
                write_clip(out, render_preset(p, seed=seed, n_frames=FRAMES, size=SIZE))
        roots.append(out)
    return roots


def annotate(*args: str) -> str:
    return subprocess.run(
        [sys.executable, "-m", "annotate.cli", *args], check=True, capture_output=True, text=True
    ).stdout


def constant_predictions(gt_root: Path, out: Path, focal_px: float) -> None:
    for scene_dir in sorted(p for p in gt_root.iterdir() if p.is_dir()):
        gt = read_scene(scene_dir, load_images=True)
        n = len(gt.image_names)
        h, w = gt.depths.shape[1:]
        k = np.array([[focal_px, 0, w / 2 - 0.5], [0, focal_px, h / 2 - 0.5], [0, 0, 1]])
        cams = np.tile(np.hstack([np.eye(3), np.zeros((3, 1))]), (n, 1, 1))
        write_scene(
            out / scene_dir.name,
            Scene(
                image_names=gt.image_names, cam_from_worlds=cams, intrinsics=np.tile(k, (n, 1, 1)),
                images=gt.images, depths=np.ones((n, h, w), np.float32), masks=np.ones((n, h, w), bool),
                sources=gt.sources,
            ),
        )  # fmt: skip


def mean_scores(lines: str) -> dict[str, float]:
    rows = [json.loads(line) for line in lines.splitlines() if line.strip()]
    keys = ("auc3", "auc30", "delta125", "focal_error_pct")
    return {k: float(np.nanmean([r[k] if r[k] is not None else np.nan for r in rows])) for k in keys} | {
        "scenes": len(rows)
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--work", type=Path, default=Path("bench-out/trainer"))
    parser.add_argument("--budget-min", type=float, default=30.0, help="wall-clock budget (without --steps)")
    parser.add_argument(
        "--steps", type=int, default=None, help="a fixed step count instead of the wall-clock budget (reproducible)"
    )
    parser.add_argument("--seeds", type=int, default=25)
    parser.add_argument("--heldout", type=int, default=3)
    parser.add_argument("--export", type=Path, default=Path("sample/work/export"))
    parser.add_argument("--pixel-area", type=int, default=96 * 128)
    parser.add_argument("--lr", type=float, default=2e-4, help="peak learning rate")
    parser.add_argument(
        "--focal-spread", type=float, default=math.sqrt(2), help="lens factors log-uniform in [1/spread, spread]"
    )
    benchdoc.add_argument(parser)
    args = parser.parse_args()
    info = benchdoc.capture(doc=args.doc)
    t0 = time.perf_counter()
    train_roots = render(args.work / "train", range(args.seeds), args.focal_spread)
    held = render(args.work / "heldout", range(1000, 1000 + args.heldout), args.focal_spread)
    print(f"rendered {len(train_roots) * len(PRESETS)} training and {len(held) * len(PRESETS)} held-out scenes "
          f"in {time.perf_counter() - t0:.0f} s")  # fmt: skip
    data = []
    for r in train_roots:
        data += ["--data", f"{r}:{0.8 / len(train_roots)}"]
    exported = len(open_root(args.export).scene_names()) if args.export.is_dir() else 0
    if exported:
        data += ["--data", f"{args.export}:0.2"]
        print(f"pipeline-exported scenes: {exported} from {args.export}")
    else:
        print(f"no pipeline export at {args.export}: synthetic scenes only")
    run = args.work / "run"
    common = [
        f"sample.pixel_area={args.pixel_area}",
        "sample.frames=[2,8]",
        "checkpoint_every=200",
        f"optim.lr={args.lr}",
    ]
    sets = [x for s in common for x in ("--set", s)]
    untrained = args.work / "untrained"
    annotate("train", *data, "--out", str(untrained), *sets, "--set", "steps=1", "--set", "optim.lr=0.0")
    t1 = time.perf_counter()
    if args.steps is not None:
        annotate("train", *data, "--out", str(run), *sets, "--set", f"steps={args.steps}")
    else:
        annotate("train", *data, "--out", str(run), *sets, "--set", "steps=100000",
                 "--set", f"max_seconds={args.budget_min * 60}")  # fmt: skip
    train_s = time.perf_counter() - t1
    steps = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])["step"]
    gt_dirs = [r / "gt" for r in held]
    focal = float(np.median([read_scene(d, load_images=False).intrinsics[:, 0, 0].mean()
                             for r in train_roots for d in sorted((r / "gt").iterdir())]))  # fmt: skip
    results = {}
    for label, ckpt in (("trained", run), ("untrained", untrained)):
        ck = sorted((ckpt / "checkpoints").glob("step-*"))[-1]
        lines = ""
        for r, g in zip(held, gt_dirs, strict=True):
            pred = args.work / f"pred-{label}" / r.name
            frames = sorted((r / "frames").iterdir())
            annotate("predict", str(ck), *map(str, frames), "--out", str(pred), "--pixel-area", str(args.pixel_area))
            lines += annotate("eval", "--pred", str(pred), "--gt", str(g), "--json")
        results[label] = mean_scores(lines)
    lines = ""
    for r, g in zip(held, gt_dirs, strict=True):
        pred = args.work / "pred-constant" / r.name
        constant_predictions(g, pred, focal)
        lines += annotate("eval", "--pred", str(pred), "--gt", str(g), "--json")
    results["constant"] = mean_scores(lines)
    summary = (f"`tiny`, {steps} steps in {train_s / 60:.1f} min, {args.pixel_area} px per frame, 2-8 frames per "
               f"sample, peak lr {args.lr}, "
               f"lens factors in [1/{args.focal_spread:.3g}, {args.focal_spread:.3g}]; "
               f"{len(train_roots) * len(PRESETS)} synthetic training scenes (weight 0.8), "
               f"{exported} exported by the pipeline{' (weight 0.2)' if exported else ''}.")  # fmt: skip
    header = ("model", "held-out scenes", "AUC@3", "AUC@30", "δ<1.25 %", "focal error %")
    rows = [(label, r["scenes"], f"{r['auc3']:.1f}", f"{r['auc30']:.1f}", f"{r['delta125']:.1f}",
             f"{r['focal_error_pct']:.1f}") for label, r in results.items()]  # fmt: skip
    table = benchdoc.table(header, rows)
    print(f"\n{summary}\n\n{table}")
    print(f"\n({(time.perf_counter() - t0) / 60:.1f} min in all)")
    benchdoc.write(args.doc, "trainer", info, summary, table)


if __name__ == "__main__":
    main()
