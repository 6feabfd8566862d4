"""Is the sfm stage bit-reproducible? Runs it several times on the same matches and prints, per run, the
md5 of the COLMAP model it wrote and its seconds.

Ingest and matches run once (the matches stage is reproducible at its default 2 threads); then the sfm
stage runs ``--runs`` times from scratch on those matches, with the given settings. With
``--set sfm.num_threads=1`` every run should write the same ``images.bin``, ``cameras.bin`` and
``points3D.bin``; at the default 2 threads COLMAP's mapper and Ceres's multi-threaded solves (above
50,000 residuals) need not.

Usage: python benchmarks/bench_repro.py SOURCE [--runs 3] [--threads 1,2] [--set sfm.num_threads=1] [--keep DIR]
[--doc PATH]. SOURCE: a video or an image folder (e.g. ../shared/data/instant_ngp_fox/images). ``--threads``:
the runs once per ``sfm.num_threads`` value, on the same matches. ``--doc``: section ``repro`` of PATH.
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

from annotate import benchdoc


def model_digest(sparse: Path) -> str:
    """md5 over the model's binary files, in name order."""
    h = hashlib.md5()
    for f in sorted(sparse.glob("*.bin")):
        h.update(f.name.encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def repeat(w: Path, source: Path, runs: int, configs: dict) -> list[tuple[str, float]]:
    """(model md5, sfm seconds) of ``runs`` sfm runs from scratch on the matches in workdir ``w``."""
    out = []
    for run in range(1, runs + 1):
        for d in w.glob("clips/*/sfm-*"):
            shutil.rmtree(d)
        shutil.rmtree(w / "manifests" / "sfm", ignore_errors=True)
        row = run_stages(w, source, "ingest,matches,sfm", configs)["sfm"]
        digest = model_digest(w / row["artifact_dir"] / "sparse")
        out.append((digest, row["seconds"]))
        print(f"run {run}: {row['status']:8s} model md5 {digest[:12]}  sfm {row['seconds']:.2f} s", flush=True)
    print(f"{len({d for d, _ in out})} distinct model(s) in {len(out)} runs")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("source", type=Path)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--threads", default=None, help="sfm.num_threads values, comma-separated (one row each)")
    ap.add_argument("--set", action="append", default=[], metavar="STAGE.KEY=JSON", help="override one setting")
    ap.add_argument("--keep", type=Path, default=None, help="work in this directory and keep it")
    benchdoc.add_argument(ap)
    args = ap.parse_args(argv)
    info = benchdoc.capture(None if argv is None else benchdoc.command_line([sys.argv[0], *argv]), args.doc)
    from stages.common.colmap_logs import route_colmap_logs

    route_colmap_logs()
    configs = parse_overrides(args.set)
    sfm = configs.get("sfm", {})
    threads = [int(t) for t in args.threads.split(",")] if args.threads else [sfm.get("num_threads")]
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench-repro-") as t:
        w = (args.keep or Path(t)) / "w"
        run_stages(w, args.source.resolve(), "ingest,matches", configs)
        for n in threads:
            cfg = {**configs, "sfm": {**sfm, **({"num_threads": n} if n is not None else {})}}
            runs = repeat(w, args.source.resolve(), args.runs, cfg)
            secs = [s for _, s in runs]
            label = "default" if n is None else str(n)
            rows.append((label, len({d for d, _ in runs}), f"{min(secs):.2f}–{max(secs):.2f}"))
    header = ("sfm threads", f"distinct models in {args.runs} runs", "sfm seconds")
    note = f"`{args.source}`: ingest and matches once, then sfm {args.runs} times from scratch per row."
    benchdoc.write(args.doc, "repro", info, note, benchdoc.table(header, rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
