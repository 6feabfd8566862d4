"""Prefilter (heuristic) and masks (motion) seconds per clip on the shared videos and GT sequences,
default configs, after an untimed ingest of each source.

Usage: python benchmarks/bench_prefilter_masks.py [--json] [--doc PATH]   (``--doc``: section
``prefilter-masks`` of PATH)
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

from annotate import benchdoc

SOURCES = [
    "video_shot_cuts_bikes/bikes.mp4",
    "video_animation_big_buck_bunny/bigbuckbunny.mp4",
    "video_screen_recording_terminal/tutorial.mp4",
    "video_static_camera_people/one-by-one-person-detection.mp4",
    "video_dynamic_lady_running/lady-running.mp4",
    "kitti_odometry_seq_a/image_l",
    "icl_nuim_livingroom1_clean_open3d/image",
    "instant_ngp_fox/images",
]


def shared_data() -> Path:
    here = Path(__file__).resolve().parents[1]
    return Path(os.environ.get("ANNOTATE_SHARED_DATA", here.parent / "shared" / "data"))


def bench(source: Path, root: Path) -> dict:
    from stages.base import ClipInput, StageContext
    from stages.ingest.stage import IngestStage
    from stages.masks.stage import MasksStage
    from stages.prefilter.stage import PrefilterStage

    clip = ClipInput("bench", str(source))
    ing = root / "ingest"
    ing.mkdir()
    row = IngestStage().process(clip, {}, StageContext(root, ing, {})).columns
    out = {"source": source.name if source.suffix else f"{source.parent.name}/{source.name}", "frames": row["n_frames"]}
    for name, stage in (("prefilter", PrefilterStage()), ("masks", MasksStage())):
        d = root / name
        d.mkdir()
        t0 = time.perf_counter()
        res = stage.process(clip, {"ingest": row}, StageContext(root, d, {"ingest": ing}))
        out[f"{name}_s"] = round(time.perf_counter() - t0, 2)
        if name == "prefilter":
            out["verdict"] = res.columns["classification"]
        else:
            out["masked"] = round(res.columns["masked_fraction"], 4)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    benchdoc.add_argument(ap)
    args = ap.parse_args()
    info = benchdoc.capture(doc=args.doc)
    results = []
    for rel in SOURCES:
        src = shared_data() / rel
        if not src.exists():
            continue
        with tempfile.TemporaryDirectory() as tmp:
            results.append(bench(src, Path(tmp)))
    tot = len(results) or 1
    mean = (
        f"mean per clip: prefilter {sum(r['prefilter_s'] for r in results) / tot:.2f} s, "
        f"masks {sum(r['masks_s'] for r in results) / tot:.2f} s"
    )
    header = ("source", "frames", "prefilter s", "masks s", "verdict", "masked share")
    rows = [(f"`{r['source']}`", r["frames"], f"{r['prefilter_s']:.2f}", f"{r['masks_s']:.2f}", r["verdict"], f"{r['masked']:.3f}")
            for r in results]  # fmt: skip
    benchdoc.write(args.doc, "prefilter-masks", info, f"Default configs; {mean}.", benchdoc.table(header, rows))
    if args.json:
        sys.stdout.write(json.dumps(results, indent=1) + "\n")
        return
    lines = [f"{'source':45s} {'frames':>6s} {'prefilter s':>11s} {'masks s':>8s}  verdict / masked"]
    for r in results:
        lines.append(
            f"{r['source']:45s} {r['frames']:6d} {r['prefilter_s']:11.2f} {r['masks_s']:8.2f}  {r['verdict']} / {r['masked']:.3f}"
        )
    lines.append(mean)
    sys.stdout.write("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
