"""Ingest stage throughput on the shared videos and folders, with the default config.

Each source runs in its own child process (so peak memory is per source): the full stage (probe with
an exact decode count, sampled decode, resize, PNG writes, content hash). Prints source frames
decoded per second, written frames per second, and the child's peak RSS.

Usage: python benchmarks/bench_ingest.py [--json] [--doc PATH]   (``--doc``: section ``ingest`` of PATH)
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import tempfile
import time
from multiprocessing import get_context
from pathlib import Path

from annotate import benchdoc

SOURCES = [
    "video_shot_cuts_bikes/bikes.mp4",
    "video_animation_big_buck_bunny/bigbuckbunny.mp4",
    "video_screen_recording_terminal/tutorial.mp4",
    "video_static_camera_people/one-by-one-person-detection.mp4",
    "video_dynamic_lady_running/lady-running.mp4",
    "kitti_odometry_seq_a/image_l",
    "instant_ngp_fox/images",
]


def shared_data() -> Path:
    here = Path(__file__).resolve().parents[1]
    return Path(os.environ.get("ANNOTATE_SHARED_DATA", here.parent / "shared" / "data"))


def _one(source: str, queue) -> None:
    from annotate.runner.task import Task, execute
    from stages.base import ClipInput
    from stages.ingest.stage import IngestStage

    with tempfile.TemporaryDirectory() as wd:
        stage = IngestStage()
        t0 = time.perf_counter()
        row = execute(Task(ClipInput("bench", source), stage, "bench", wd))
        seconds = time.perf_counter() - t0
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    queue.put(
        {
            "row": {k: row[k] for k in ("status", "error", "n_source_frames", "n_frames", "width", "height")},
            "seconds": seconds,
            "peak_mb": peak_mb,
        }
    )


def measure(source: Path) -> dict:
    ctx = get_context("spawn")
    q = ctx.Queue()
    p = ctx.Process(target=_one, args=(str(source), q))
    p.start()
    out = q.get()
    p.join()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    benchdoc.add_argument(ap)
    args = ap.parse_args()
    info = benchdoc.capture(doc=args.doc)
    root = shared_data()
    results = []
    for rel in SOURCES:
        if not (root / rel).exists():
            print(f"(skipping {rel}: not under {root})")
            continue
        r = measure(root / rel)
        row = r["row"]
        res = {
            "source": rel,
            "status": row["status"],
            "source_frames": row["n_source_frames"],
            "written_frames": row["n_frames"],
            "size": f"{row['width']}x{row['height']}",
            "seconds": round(r["seconds"], 2),
            "source_fps": round((row["n_source_frames"] or 0) / r["seconds"], 1),
            "written_fps": round((row["n_frames"] or 0) / r["seconds"], 1),
            "peak_rss_mb": round(r["peak_mb"]),
        }
        results.append(res)
    tot_src = sum(r["source_frames"] or 0 for r in results)
    tot_s = sum(r["seconds"] for r in results)
    total = f"{tot_src} source frames in {tot_s:.1f} s = {tot_src / tot_s:.1f} source frames/s on one core"
    header = (
        "source",
        "status",
        "source frames",
        "written",
        "size",
        "seconds",
        "source frames/s",
        "written/s",
        "peak RSS MB",
    )
    rows = [[f"`{r['source']}`", *(r[k] for k in list(r)[1:])] for r in results]
    benchdoc.write(
        args.doc, "ingest", info, f"Default config, one process per source; {total}.", benchdoc.table(header, rows)
    )
    if args.json:
        print(json.dumps(results, indent=1))
        return 0
    print("ingest stage, default config (max_side 640, 6 fps, <= 64 frames), one process per source")
    print(
        f"{'source':<58} {'src fr':>6} {'out':>4} {'size':>9} {'s':>6} {'src fr/s':>9} {'out fr/s':>9} {'peak MB':>8}"
    )
    for r in results:
        print(
            f"{r['source']:<58} {r['source_frames']:>6} {r['written_frames']:>4} {r['size']:>9} {r['seconds']:>6.2f} "
            f"{r['source_fps']:>9.1f} {r['written_fps']:>9.1f} {r['peak_rss_mb']:>8}"
        )
    print(f"total: {total}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
