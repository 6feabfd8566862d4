"""MVS benchmark and acceptance runs.

``speed``: seconds per frame and peak memory of the ``patchmatch`` backend at 320x240 and 640x480
(synthetic ``static-orbit`` frames, GT cameras), photometric + geometric passes. Wall and CPU seconds are
both printed: on a shared machine the wall time depends on the load (check ``uptime``).

``accept CASE [CASE ...]``: the mvs and consistency stages (``process`` with a hand-built context, GT cameras as the
sfm scene) on a case, scored with :func:`annotate.evaluation.evaluate_scene` against its GT.
CASE: ``middlebury`` (2 frames), ``icl`` (first ``--frames`` frames), ``static-orbit``, ``dynamic-people``
(GT dynamic masks given as the masks stage's output).

    .venv/bin/python benchmarks/bench_mvs.py speed [--frames 3] [--threads 2] [--sizes 320x240,640x480] [--runs 1]
    .venv/bin/python benchmarks/bench_mvs.py accept middlebury icl static-orbit dynamic-people [--frames N]

``--doc PATH``: the table goes into section ``mvs-speed`` or ``mvs-accept`` of PATH.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import resource
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotate import benchdoc  # noqa: E402
from annotate.evaluation import evaluate_scene  # noqa: E402
from annotate.gt import ReaderOptions, read_gt  # noqa: E402
from annotate.synth.clip import render_preset  # noqa: E402
from stages.base import ClipInput, StageContext  # noqa: E402
from stages.common.layout import Scene, read_scene, write_scene  # noqa: E402
from stages.consistency.stage import ConsistencyStage  # noqa: E402
from stages.mvs.patchmatch import run_patchmatch  # noqa: E402
from stages.mvs.stage import MVSStage  # noqa: E402
from stages.mvs.views import depth_ranges_cameras, select_sources_cameras  # noqa: E402

DATA = ROOT.parent / "shared" / "data"


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def speed(args: argparse.Namespace) -> str:
    """Prints the timings; returns them as a Markdown table (one row per size, every run's seconds)."""
    torch.set_num_threads(1)  # as the stage runs it: the threads evaluate cost chunks (stages.mvs.chunks)
    cfg = MVSStage.Config.from_dict({**json.loads(args.mvs), "threads": args.threads})
    print(
        f"threads={args.threads}  frames={args.frames}  mvs config {args.mvs} (load: {Path('/proc/loadavg').read_text().split()[0]})"
    )
    print(f"{'size':>9s} {'s/frame':>8s} {'cpu s/frame':>12s} {'peak RSS MB':>12s}")
    rows = []
    for size in args.sizes.split(","):
        w, h = (int(x) for x in size.split("x"))
        clip = render_preset("static-orbit", seed=0, n_frames=12, size=(w, h))
        vo = cfg.view_options()
        src = select_sources_cameras(clip.cam_from_worlds, vo)
        rng = depth_ranges_cameras(clip.cam_from_worlds, src, vo)
        keep = set(range(4, 4 + args.frames))
        src = [s if i in keep else [] for i, s in enumerate(src)]
        if cfg.compile:  # compile outside the timing (one graph per image size and pass kind)
            warm = [s if i == 4 else [] for i, s in enumerate(src)]
            t0 = time.perf_counter()
            run_patchmatch(
                list(clip.images), clip.intrinsics, clip.cam_from_worlds, warm, rng, None, cfg.patchmatch_options("cpu")
            )
            print(f"{size:>9s} warm-up incl. compiling: {time.perf_counter() - t0:.1f} s")
        secs, cpus = [], []
        for _ in range(args.runs):
            t0, c0 = time.perf_counter(), time.process_time()
            run_patchmatch(
                list(clip.images), clip.intrinsics, clip.cam_from_worlds, src, rng, None, cfg.patchmatch_options("cpu")
            )
            secs.append((time.perf_counter() - t0) / args.frames)
            cpus.append((time.process_time() - c0) / args.frames)
            print(f"{size:>9s} {secs[-1]:8.2f} {cpus[-1]:12.2f} {_peak_mb():12.0f}")
        rows.append(
            (
                f"{w} × {h}",
                " / ".join(f"{x:.2f}" for x in secs),
                " / ".join(f"{x:.2f}" for x in cpus),
                f"{_peak_mb():.0f}",
            )
        )
    note = (
        f"`patchmatch`, photometric + geometric passes, timed over {args.frames} frame(s) of `static-orbit` with GT "
        f"cameras; mvs config `{args.mvs}`, `mvs.threads = {args.threads}`. Each run's seconds; the process's peak RSS."
    )
    header = ("frame size", "seconds per frame", "CPU seconds per frame", "peak RSS MB")
    return note + "\n\n" + benchdoc.table(header, rows)


def _input_scene(case: str, frames: int) -> tuple[Scene, Scene, np.ndarray | None]:
    """(input scene: images + K + poses, GT scene, movable masks or None)."""
    if case == "middlebury":
        gt = read_gt(DATA / "middlebury2014_motorcycle_stereo")
    elif case == "icl":
        gt = read_gt(DATA / "icl_nuim_livingroom1_clean_open3d", options=ReaderOptions(max_frames=frames))
    else:
        gt = render_preset(case, seed=0, n_frames=frames).to_scene()
    movers = gt.dynamic_masks if gt.dynamic_masks is not None and gt.dynamic_masks.any() else None
    inp = Scene(gt.image_names, gt.cam_from_worlds, gt.intrinsics, images=gt.images, sources=gt.sources)
    return inp, gt, movers


def _fmt(v: float | None, spec: str) -> str:
    return "–" if v is None else spec.format(v)


def accept_case(case: str, args: argparse.Namespace) -> tuple:
    """Prints one case's scores; returns its table row."""
    inp, gt, movers = _input_scene(case, args.frames)
    mvs_cfg = MVSStage.Config.from_dict(json.loads(args.mvs))
    cons_cfg = ConsistencyStage.Config.from_dict(json.loads(args.consistency))
    clip = ClipInput(clip_id=case, source=case)
    with tempfile.TemporaryDirectory(prefix="bench-mvs-") as tmp:
        root = Path(tmp)
        write_scene(root / "sfm" / "scene", inp)
        up = {"sfm": root / "sfm"}
        if movers is not None:
            (root / "masks" / "masks").mkdir(parents=True)
            for name, m in zip(inp.image_names, movers, strict=True):
                cv2.imwrite(
                    str(root / "masks" / "masks" / (Path(name).stem + ".png")), np.where(m, 255, 0).astype(np.uint8)
                )
            up["masks"] = root / "masks"
        (root / "mvs").mkdir()
        t0 = time.perf_counter()
        r1 = MVSStage(mvs_cfg).process(clip, {}, StageContext(root, root / "mvs", up))
        t_mvs = time.perf_counter() - t0
        (root / "cons").mkdir()
        r2 = ConsistencyStage(cons_cfg).process(
            clip, {}, StageContext(root, root / "cons", {**up, "mvs": root / "mvs"})
        )
        raw = read_scene(root / "mvs" / "scene", load_images=False)
        out = read_scene(root / "cons" / "scene", load_images=False)
    raw = dataclasses.replace(raw, masks=raw.depths > 0)
    m_raw = evaluate_scene(raw, gt)
    m = evaluate_scene(out, gt)
    gt_has = gt.depths > 0
    valid_on_gt = float((out.masks & gt_has).sum() / gt_has.sum())
    on_movers = int((out.masks & movers).sum()) if movers is not None else 0
    print(f"case={case} frames={len(inp)} size={inp.images[0].shape[1]}x{inp.images[0].shape[0]}")
    print(f"mvs: {r1.status} {t_mvs / len(inp):.2f} s/frame; consistency: {r2.status} {r2.reason or ''}")
    for label, r in (("raw mvs    ", m_raw), ("consistency", m)):
        print(
            f"{label}  : delta125 {_fmt(r.delta125, '{:.2f}%')}  absrel {_fmt(r.absrel, '{:.4f}')}  "
            f"valid {_fmt(r.valid_fraction, '{:.3f}')}"
        )
    print(f"valid share of GT-depth pixels {valid_on_gt:.3f}; valid pixels on moving objects: {on_movers}")
    print(json.dumps({"columns_mvs": r1.columns, "columns_consistency": r2.columns}, default=str))
    size = f"{inp.images[0].shape[1]} × {inp.images[0].shape[0]}"
    return (
        case, len(inp), size, _fmt(m_raw.delta125, "{:.2f} %"), _fmt(m.delta125, "{:.2f} %"), _fmt(m.absrel, "{:.4f}"),
        f"{100 * m.valid_fraction:.0f} %", f"{100 * valid_on_gt:.0f} %", on_movers if movers is not None else "–",
        f"{t_mvs / len(inp):.2f}", r2.status,
    )  # fmt: skip


def accept(args: argparse.Namespace) -> str:
    """Every case of ``args.cases``; returns the Markdown table."""
    rows = [accept_case(case, args) for case in args.cases]
    header = ("case", "frames", "size", "mvs δ<1.25", "δ<1.25", "AbsRel", "valid pixels", "valid of GT-depth pixels",
              "valid pixels on movers", "mvs s/frame", "consistency")  # fmt: skip
    note = 'mvs and consistency with the GT cameras; δ<1.25 and AbsRel after consistency, "mvs δ<1.25" before it.'
    return note + "\n\n" + benchdoc.table(header, rows)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    sp = sub.add_parser("speed")
    sp.add_argument("--frames", type=int, default=3)
    sp.add_argument("--threads", type=int, default=2)
    sp.add_argument("--sizes", default="320x240,640x480")
    sp.add_argument("--runs", type=int, default=1, help="timed runs per size")
    sp.add_argument("--mvs", default="{}", help="mvs stage config as JSON")
    sa = sub.add_parser("accept")
    sa.add_argument("cases", nargs="+", choices=["middlebury", "icl", "static-orbit", "dynamic-people"])
    sa.add_argument("--frames", type=int, default=24)
    sa.add_argument("--mvs", default="{}", help="mvs config as JSON")
    sa.add_argument("--consistency", default="{}", help="consistency config as JSON")
    for p in (sp, sa):
        benchdoc.add_argument(p)
    args = ap.parse_args()
    info = benchdoc.capture(doc=args.doc)
    table = speed(args) if args.cmd == "speed" else accept(args)
    benchdoc.write(args.doc, {"speed": "mvs-speed", "accept": "mvs-accept"}[args.cmd], info, table)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
