"""End-to-end acceptance: ``annotate run --stage all`` on the shared real cases plus the synthetic
suite, then every clip's outcome against what it should be.

Steps (all under ``--out``, default ``./acceptance``): render the synthetic suite; convert the shared cases'
ground truth to unified-layout scenes (``gt/<case>``) next to the suite's; write the clip list and a CPU-sized
config (``--max-frames`` frames a clip, frames at most ``--max-side`` pixels, the sample's lighter PatchMatch);
run every stage; evaluate the workdir. It prints the eval table and yield, then the verdicts:

- every clip that should be rejected (synthetic presets whose expected verdict is not ACCEPT; the
  shared videos with cuts, animation, a screen recording or a static camera) is rejected;
- every accepted clip with ground truth has AUC@30 >= 95, a focal length within 3 % of the GT's (the depth
  error budget sfm's focal-uncertainty check holds to) and, where the GT has depth, delta<1.25 >= 99 %.

Exit status 1 when a verdict fails. ``python benchmarks/bench_acceptance.py [--out DIR] [-j 2] [--doc PATH]``;
``--doc``: the outcome and tables go into section ``acceptance`` of PATH.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from annotate import benchdoc  # noqa: E402

#: shared case -> (input path inside the case, has GT)
SHARED = {
    "strecha_fountain_p11": ("images", True),
    "middlebury_mvs_temple_sparse_ring": ("images", True),
    "middlebury2014_motorcycle_stereo": ("images", True),
    "kitti_odometry_seq_a": ("image_l", True),
    "icl_nuim_livingroom1_clean_open3d": ("image", True),
    "instant_ngp_fox": ("images", True),
    "video_shot_cuts_bikes": ("bikes.mp4", False),
    "video_animation_big_buck_bunny": ("bigbuckbunny.mp4", False),
    "video_screen_recording_terminal": ("tutorial.mp4", False),
    "video_static_camera_people": ("one-by-one-person-detection.mp4", False),
    "video_dynamic_lady_running": ("lady-running.mp4", False),
    "multiview_sacre_coeur_hloc": ("mapping", False),
    "image_pairs_lightglue_assets": (".", False),
}
#: shared cases whose calibration is a file of the case rather than one beside its images: the run gets a
#: folder of links to the images plus the calibration file ingest reads (Middlebury's calib.txt), as the
#: dataset ships it
CALIBRATION = {"middlebury2014_motorcycle_stereo": "gt/calib.json"}
#: shared cases the pre-filter must reject (data/README.md)
MUST_REJECT = {
    "video_shot_cuts_bikes",
    "video_animation_big_buck_bunny",
    "video_screen_recording_terminal",
    "video_static_camera_people",
}


def shared_data() -> Path:
    return Path(os.environ.get("ANNOTATE_SHARED_DATA", REPO.parent / "shared" / "data"))


def cli(*args: str) -> None:
    cmd = [sys.executable, "-m", "annotate", *args]
    print("$ annotate " + " ".join(args), flush=True)
    subprocess.run(cmd, check=True, cwd=REPO)


def _with_calibration(images: Path, calib: Path, folder: Path) -> Path:
    """``folder`` with links to the images of ``images`` and the Middlebury ``calib.txt`` ingest reads, made
    from a JSON calibration of a rectified pair (fx, fy, cx, cy, doffs_px, baseline_m, width, height;
    the right camera's cx is the left's plus doffs)."""
    folder.mkdir(parents=True, exist_ok=True)
    for image in sorted(p for p in images.iterdir() if p.suffix.lower() in (".png", ".jpg", ".jpeg")):
        if not (folder / image.name).exists():
            (folder / image.name).symlink_to(image)
    from stages.common.calib_files import format_middlebury_calib, middlebury_calib_from_json

    c = middlebury_calib_from_json(json.loads(calib.read_text()))
    (folder / "calib.txt").write_text(format_middlebury_calib(c))
    return folder.resolve()


def prepare(out: Path, max_frames: int, max_side: int) -> tuple[Path, Path, dict[str, bool]]:
    """Suite, GT scenes, clip list and config; returns (list, config, {source: must be rejected})."""
    from annotate.gt import ReaderOptions, convert

    synth, gt = out / "synth", out / "gt"
    if not (synth / "videos.txt").exists():
        cli("synth", str(synth), "--suite")
    gt.mkdir(parents=True, exist_ok=True)
    sources: dict[str, bool] = {}
    for meta_path in sorted((synth / "gt").glob("*/meta.json")):
        name = meta_path.parent.name
        link = gt / name
        if not link.exists():
            link.symlink_to(meta_path.parent.resolve())
        expected = json.loads(meta_path.read_text())["expected_verdict"]
        sources[str((synth / "videos" / f"{name}.mp4").resolve())] = expected != "ACCEPT"
    root = shared_data()
    for case, (inner, has_gt) in SHARED.items():
        if not (root / case).is_dir():
            print(f"(skipping {case}: not under {root})")
            continue
        if has_gt and not (gt / case).exists():
            convert(root / case, gt / case, "auto", ReaderOptions())
        src = (root / case / inner).resolve()
        if case in CALIBRATION:
            src = _with_calibration(src, root / case / CALIBRATION[case], out / "inputs" / case / inner)
        sources[str(src)] = case in MUST_REJECT
    lst = out / "clips.txt"
    lst.write_text("".join(f"{s}\n" for s in sources))
    cfg = out / "acceptance.toml"
    cfg.write_text(
        f"[ingest]\nmax_frames = {max_frames}\nmax_side = {max_side}\n\n[mvs]\nwindow_radius = 3\nnum_sources = 3\n"
    )
    return lst, cfg, sources


def _fmt(v: float | None, spec: str) -> str:
    return "–" if v is None else spec.format(v)


def report(results: list, seconds: float, problems: list[str]) -> list[str]:
    """The outcome sentence, the accepted clips with GT and the rejected clips, as Markdown blocks."""
    from annotate.evaluation.workdir import yield_summary
    from stages.export.layout_export import base_scene_name

    y = yield_summary([o for o, _ in results])
    stopped = "stopped by " + (", ".join(f"{s} ({n})" for s, n in y["stopped_at"].items()) or "none")
    verdict = "**PASS**" if not problems else "**FAIL**"
    blocks = [
        f"{verdict}, {seconds:.0f} s for the run. **{y['accepted']} of {y['clips']} clips are accepted**; {stopped}. "
        "The checks: every clip that should be rejected is; every accepted clip with GT has AUC@30 >= 95, a focal "
        "length within 3 % of the GT's and, where the GT has depth, δ<1.25 >= 99 %. Accepted clips with GT:"
    ]
    accepted = [(base_scene_name(o.source), m) for o, m in results if o.accepted and m.auc30 is not None]
    blocks.append(benchdoc.table(
        ("clip", "AUC@3", "AUC@30", "f", "δ<1.25", "AbsRel", "valid pixels"),
        [(f"`{name}`", _fmt(m.auc3, "{:.1f}"), _fmt(m.auc30, "{:.1f}"), _fmt(m.focal_error_pct, "{:.2f} %"),
          _fmt(m.delta125, "{:.1f} %"), _fmt(m.absrel, "{:.3f}"), _fmt(m.valid_fraction and 100 * m.valid_fraction, "{:.0f} %")) for name, m in accepted],
    ))  # fmt: skip
    rejected = [(f"`{base_scene_name(o.source)}`", o.stage, o.reason or "–") for o, _ in results if not o.accepted]
    blocks.append("Rejected:\n\n" + benchdoc.table(("clip", "stage", "reason"), rejected))
    if problems:
        blocks.append("\n".join(f"- {p}" for p in problems))
    return blocks


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=REPO / "acceptance")
    ap.add_argument("-j", "--workers", type=int, default=2)
    ap.add_argument("--max-frames", type=int, default=24)
    ap.add_argument("--max-side", type=int, default=480)
    benchdoc.add_argument(ap)
    args = ap.parse_args()
    info = benchdoc.capture(doc=args.doc)
    out = args.out.resolve()
    out.mkdir(parents=True, exist_ok=True)
    lst, cfg, must_reject = prepare(out, args.max_frames, args.max_side)
    t0 = time.perf_counter()
    cli("run", "--stage", "all", "-w", str(out / "work"), "--config", str(cfg), "-j", str(args.workers),
        "--no-progress", str(lst))  # fmt: skip
    seconds = time.perf_counter() - t0
    print(f"run: {seconds:.0f} s wall, {len(must_reject)} clips")
    cli("eval", "--workdir", str(out / "work"), "--gt", str(out / "gt"))

    from annotate.evaluation.workdir import evaluate_workdir

    problems = []
    results = evaluate_workdir(out / "work", out / "gt")
    for outcome, m in results:
        src = str(Path(outcome.source).resolve())
        if must_reject.get(src) and outcome.accepted:
            problems.append(f"{src}: accepted, should be rejected")
        if outcome.accepted and m.auc30 is not None:
            if m.auc30 < 95:
                problems.append(f"{src}: accepted with AUC@30 {m.auc30:.1f} < 95")
            if m.focal_error_pct is not None and m.focal_error_pct > 3.0:
                problems.append(f"{src}: accepted with a focal length {m.focal_error_pct:.2f} % off (> 3 %)")
            if m.delta125 is not None and m.delta125 < 99:
                problems.append(f"{src}: accepted with delta<1.25 {m.delta125:.2f} % < 99 %")
    print("\nacceptance: " + ("PASS" if not problems else "FAIL"))
    for p in problems:
        print(f"  {p}")
    benchdoc.write(args.doc, "acceptance", info, *report(results, seconds, problems))
    return 1 if problems else 0


if __name__ == "__main__":
    sys.exit(main())
