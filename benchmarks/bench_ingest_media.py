"""Speed of the ingest media layer on the shared cases: probe, full decode + RGB conversion, sampled reads.

Usage: python benchmarks/bench_ingest_media.py [shared data dir] [--doc PATH]   (default: $ANNOTATE_SHARED_DATA
or ../shared/data). Prints one table row per source; the numbers are frames per second of wall time.
``--doc``: the table goes into section ``ingest-media`` of PATH.
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from annotate import benchdoc
from stages.ingest.media import probe, read_frames, sample_indices

SOURCES = [
    "video_shot_cuts_bikes/bikes.mp4",
    "video_animation_big_buck_bunny/bigbuckbunny.mp4",
    "video_screen_recording_terminal/tutorial.mp4",
    "video_static_camera_people/one-by-one-person-detection.mp4",
    "video_dynamic_lady_running/lady-running.mp4",
    "strecha_fountain_p11/images",
    "kitti_odometry_seq_a/image_l",
    "icl_nuim_livingroom1_clean_open3d/image",
    "instant_ngp_fox/images",
]


def _timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main(root: Path) -> list[tuple]:
    """One row per source: name, frames, size, probe s, probe f/s, packets s, all-frames RGB f/s, sampled
    frames, sampled s."""
    print(
        f"{'source':<34} {'frames':>6} {'size':>10} {'probe s':>8} {'probe f/s':>10} {'packets s':>9} "
        f"{'all rgb f/s':>11} {'sampled':>7} {'sampled s':>9}"
    )
    rows = []
    for rel in SOURCES:
        src = root / rel
        if not src.exists():
            print(f"(skipping {rel}: not under {root})")
            continue
        info, t_probe = _timed(lambda src=src: probe(src))
        t_packets = _timed(lambda src=src: probe(src, count="packets"))[1] if info.kind == "video" else float("nan")
        n_all, t_all = _timed(
            lambda src=src, info=info: sum(1 for _ in read_frames(src, range(info.n_frames), max_side=None, info=info))
        )
        idx = sample_indices(info.n_frames, info.fps, target_fps=2.0, stride=1, max_frames=100)
        n_s, t_s = _timed(
            lambda src=src, idx=idx, info=info: sum(1 for _ in read_frames(src, idx, max_side=512, info=info))
        )
        print(
            f"{rel.split('/')[0][:34]:<34} {info.n_frames:>6} {info.width:>5}x{info.height:<4} {t_probe:>8.3f} "
            f"{info.n_frames / t_probe:>10.0f} {t_packets:>9.3f} {n_all / t_all:>11.0f} {n_s:>7} {t_s:>9.3f}"
        )
        rows.append((
            f"`{rel.split('/')[0]}`", info.n_frames, f"{info.width}x{info.height}", f"{t_probe:.3f}",
            f"{info.n_frames / t_probe:.0f}", "–" if info.kind != "video" else f"{t_packets:.3f}",
            f"{n_all / t_all:.0f}", n_s, f"{t_s:.3f}",
        ))  # fmt: skip
    return rows


HEADER = ("source", "frames", "size", "probe s", "probe frames/s", "packet count s", "all frames RGB frames/s",
          "sampled", "sampled s")  # fmt: skip


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument(
        "root",
        nargs="?",
        type=Path,
        default=Path(
            os.environ.get("ANNOTATE_SHARED_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data")
        ),
    )
    benchdoc.add_argument(ap)
    args = ap.parse_args()
    run = benchdoc.capture(doc=args.doc)
    note = (
        "Rates: frames per second of wall time. Sampled: 2 frames a second of video (at most 100), read at <= 512 px."
    )
    benchdoc.write(args.doc, "ingest-media", run, note, benchdoc.table(HEADER, main(args.root)))
