"""Is the sfm stage bit-reproducible? Runs it several times on the same matches and prints, per run, the
md5 of the COLMAP model it wrote and its seconds.

Ingest and matches run once (the matches stage is reproducible at its default 2 threads); then the sfm
stage runs ``--runs`` times from scratch on those matches, with the given settings. With
``--set sfm.num_threads=1`` every run should write the same ``images.bin``, ``cameras.bin`` and
``points3D.bin``; at the default 2 threads COLMAP's mapper and Ceres's multi-threaded solves (above
50,000 residuals) need not.

Usage: python benchmarks/bench_repro.py SOURCE [--runs 3] [--set sfm.num_threads=1] [--keep DIR]
SOURCE: a video or an image folder (e.g. ../shared/data/instant_ngp_fox/images).
"""

from __future__ import annotations

import argparse
import hashlib
import shutil
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_sfm import parse_overrides, run_stages  # the benchmarks folder is not a package


def model_digest(sparse: Path) -> str:
    """md5 over the model's binary files, in name order."""
    h = hashlib.md5()
    for f in sorted(sparse.glob("*.bin")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("source", type=Path)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--set", action="append", default=[], metavar="STAGE.KEY=JSON", help="override one setting")
    ap.add_argument("--keep", type=Path, default=None, help="work in this directory and keep it")
    args = ap.parse_args(argv)
    from stages.common.colmap_logs import route_colmap_logs

    route_colmap_logs()
    configs = parse_overrides(args.set)
    with tempfile.TemporaryDirectory(prefix="bench-repro-") as t:
        w = (args.keep or Path(t)) / "w"
        run_stages(w, args.source.resolve(), "ingest,matches", configs)
        digests = []
        for run in range(1, args.runs + 1):
            for d in w.glob("clips/*/sfm-*"):
                shutil.rmtree(d)
            shutil.rmtree(w / "manifests" / "sfm", ignore_errors=True)
            row = run_stages(w, args.source.resolve(), "ingest,matches,sfm", configs)["sfm"]
            digest = model_digest(w / row["artifact_dir"] / "sparse")
            digests.append(digest)
            print(f"run {run}: {row['status']:8s} model md5 {digest[:12]}  sfm {row['seconds']:.2f} s", flush=True)
        print(f"{len(set(digests))} distinct model(s) in {len(digests)} runs")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
