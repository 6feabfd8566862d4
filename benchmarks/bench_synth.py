"""Time the synthetic suite: every preset at 320x240 (default frame counts) rendered and written
(mp4 + PNG frames + unified-layout GT) into a temporary folder. Target: under 2 minutes in all.

    .venv/bin/python benchmarks/bench_synth.py [--size 320x240] [--seed 0] [--keep DIR] [--doc PATH]

``--doc``: the table goes into section ``synth`` of PATH (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from annotate import benchdoc
from annotate.synth.clip import render_preset
from annotate.synth.presets import PRESET_NAMES
from annotate.synth.textures import default_bank
from annotate.synth.writer import write_clip, write_lists


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--size", default="320x240")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--keep", type=Path, default=None, help="write into DIR instead of a temp folder")
    benchdoc.add_argument(ap)
    args = ap.parse_args()
    info = benchdoc.capture(doc=args.doc)
    width, height = (int(x) for x in args.size.lower().split("x"))
    t_all = time.perf_counter()
    t0 = time.perf_counter()
    default_bank()
    t_bank = time.perf_counter() - t0
    with tempfile.TemporaryDirectory(prefix="bench-synth-") as tmp:
        out = args.keep or Path(tmp)
        print(f"{'preset':24s} {'frames':>6s} {'render s':>9s} {'write s':>8s} {'total s':>8s} {'s/frame':>8s}")
        rows = []
        for name in PRESET_NAMES:
            t0 = time.perf_counter()
            clip = render_preset(name, seed=args.seed, size=(width, height))
            t1 = time.perf_counter()
            write_clip(out, clip)
            t2 = time.perf_counter()
            rows.append(
                (name, len(clip), f"{t1 - t0:.2f}", f"{t2 - t1:.2f}", f"{t2 - t0:.2f}", f"{(t2 - t0) / len(clip):.3f}")
            )
            print(
                f"{name:24s} {len(clip):6d} {t1 - t0:9.2f} {t2 - t1:8.2f} {t2 - t0:8.2f} {(t2 - t0) / len(clip):8.3f}"
            )
        write_lists(out)
    total = time.perf_counter() - t_all
    total_frames = sum(r[1] for r in rows)
    summary = (
        f"{len(PRESET_NAMES)} presets, {total_frames} frames at {width}x{height}, in {total:.1f} s "
        f"(texture bank {t_bank:.2f} s)."
    )
    print(f"texture bank: {t_bank:.2f} s")
    print(f"TOTAL: {total:.1f} s for {len(PRESET_NAMES)} presets, {total_frames} frames at {width}x{height}")
    header = ("preset", "frames", "render s", "write s", "total s", "s/frame")
    benchdoc.write(args.doc, "synth", info, summary, benchdoc.table(header, rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
