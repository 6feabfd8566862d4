"""Prefilter (heuristic) verdicts and seconds per clip on the `make run` suite and on real videos.

Sources: every synthetic preset (``annotate synth DIR --suite``, ingested with ``configs/sample.toml``),
the shared bikes video with its known cuts, and the shared GT image sequences (KITTI, ICL-NUIM, fox,
Strecha) encoded as 10 fps lossless H.264 at most 640 px on the longest side. Each source is ingested
untimed; the prefilter stage's ``process`` is timed. Prints per clip: frames, seconds, classification,
reason code (when the stage writes one) and cut frames; then the mean seconds per clip of each group.

Usage: python benchmarks/bench_prefilter_cuts.py [--keep DIR] [--json] [--doc PATH]   (``--doc``: section
``prefilter-cuts`` of PATH)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
import tomllib
from pathlib import Path

from annotate import benchdoc

ROOT = Path(__file__).resolve().parents[1]
SEQUENCES = {
    "kitti": "kitti_odometry_seq_a/image_l",
    "icl": "icl_nuim_livingroom1_clean_open3d/image",
    "fox": "instant_ngp_fox/images",
    "strecha": "strecha_fountain_p11/images",
}
BIKES = "video_shot_cuts_bikes/bikes.mp4"


def shared_data() -> Path:
    return Path(os.environ.get("ANNOTATE_SHARED_DATA", ROOT.parent / "shared" / "data"))


def prepare(out: Path) -> list[tuple[str, str, Path]]:
    """Render the suite and encode the sequences under ``out``; (group, name, video path) per source."""
    from annotate.synth.presets import PRESET_NAMES
    from annotate.synth.video import encode_image_folder
    from annotate.synth.writer import write_suite

    write_suite(out / "suite")
    sources = [("suite", p, out / "suite" / "videos" / f"{p}.mp4") for p in PRESET_NAMES]
    data = shared_data()
    if (data / BIKES).is_file():
        sources.append(("real", "bikes", data / BIKES))
    for name, rel in SEQUENCES.items():
        if not (data / rel).is_dir():
            continue
        video = out / "real" / f"{name}.mp4"
        if not video.is_file():
            video.parent.mkdir(parents=True, exist_ok=True)
            encode_image_folder(data / rel, video, fps=10.0, max_side=640)
        sources.append(("real", name, video))
    return sources


def bench(group: str, name: str, source: Path, root: Path) -> dict:
    from stages.base import ClipInput, StageContext
    from stages.ingest.stage import Config as IngestConfig
    from stages.ingest.stage import IngestStage
    from stages.prefilter.stage import PrefilterStage

    sample = tomllib.loads((ROOT / "configs" / "sample.toml").read_text()).get("ingest", {})
    ingest = IngestStage(IngestConfig.from_dict(sample) if group == "suite" else None)
    clip = ClipInput("bench", str(source))
    ing = root / "ingest"
    ing.mkdir()
    row = ingest.process(clip, {}, StageContext(root, ing, {})).columns
    d = root / "prefilter"
    d.mkdir()
    t0 = time.perf_counter()
    res = PrefilterStage().process(clip, {"ingest": row}, StageContext(root, d, {"ingest": ing}))
    seconds = time.perf_counter() - t0
    c = res.columns
    return {
        "group": group,
        "source": name,
        "frames": row["n_frames"],
        "prefilter_s": round(seconds, 2),
        "verdict": c["classification"],
        "reason_code": res.reason_code,
        "cut_frames": list(c.get("cut_frames") or []),
        "reason": c["verdict_reason"],
    }


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--keep", type=Path, default=None, help="render and encode into DIR (reused when rerun)")
    ap.add_argument("--json", action="store_true")
    benchdoc.add_argument(ap)
    args = ap.parse_args()
    info = benchdoc.capture(doc=args.doc)
    with tempfile.TemporaryDirectory() as tmp:
        out = args.keep or Path(tmp)
        results = []
        for group, name, source in prepare(out):
            with tempfile.TemporaryDirectory() as work:
                results.append(bench(group, name, source, Path(work)))
    means = {}  # group -> (mean seconds per clip, clips)
    for group in ("suite", "real"):
        times = [r["prefilter_s"] for r in results if r["group"] == group]
        if times:
            means[group] = (sum(times) / len(times), len(times))
    mean = "Mean prefilter seconds per clip: " + ", ".join(f"{g} {m:.2f} ({n} clips)" for g, (m, n) in means.items())
    header = ("group", "source", "frames", "seconds", "verdict", "reason code", "cut frames")
    rows = [(r["group"], f"`{r['source']}`", r["frames"], f"{r['prefilter_s']:.2f}", r["verdict"],
             f"`{r['reason_code']}`" if r["reason_code"] else "–", ", ".join(map(str, r["cut_frames"])) or "–")
            for r in results]  # fmt: skip
    benchdoc.write(args.doc, "prefilter-cuts", info, mean + ".", benchdoc.table(header, rows))
    if args.json:
        sys.stdout.write(json.dumps(results, indent=1) + "\n")
        return 0
    lines = [f"{'group':5s} {'source':22s} {'frames':>6s} {'seconds':>7s}  {'verdict':11s} {'code':28s} cut frames"]
    for r in results:
        lines.append(
            f"{r['group']:5s} {r['source']:22s} {r['frames']:6d} {r['prefilter_s']:7.2f}  {r['verdict']:11s} "
            f"{r['reason_code'] or '-':28s} {r['cut_frames']}"
        )
    sys.stdout.write("\n".join([*lines, mean]) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
