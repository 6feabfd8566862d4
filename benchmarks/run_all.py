"""`make bench`: run every benchmark script in this folder, one after another, printing their figures."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).parent
#: (script, arguments), in the order `make bench` runs them. bench_sfm also runs pycolmap's default
#: pipelines and, when Debian's `colmap` is installed, the COLMAP command line, on every clip.
ORDER = [
    ("bench_synth.py", []),
    ("bench_ingest.py", []),
    ("bench_ingest_media.py", []),
    ("bench_prefilter_masks.py", []),
    ("bench_mvs.py", ["speed", "--threads", "1"]),
    ("bench_sfm.py", ["--scaling"]),
]


def main() -> int:
    named = {name for name, _ in ORDER}
    scripts = [(HERE / s, a) for s, a in ORDER if (HERE / s).exists()]
    scripts += [(p, []) for p in sorted(HERE.glob("bench_*.py")) if p.name not in named]
    failed = []
    for script, args in scripts:
        print(f"\n=== {script.name} {' '.join(args)}", flush=True)
        t0 = time.perf_counter()
        rc = subprocess.call([sys.executable, str(script), *args])
        print(f"--- {script.name}: exit {rc}, {time.perf_counter() - t0:.1f} s", flush=True)
        if rc:
            failed.append(script.name)
    if failed:
        print(f"\nfailed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
