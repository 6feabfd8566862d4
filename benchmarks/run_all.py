"""`make bench`: run the benchmark scripts one after another; each writes its marked section(s) of
docs/benchmarks.md (``--doc``) with the arguments of the documented tables.

    python benchmarks/run_all.py [--list] [--only SECTION,...] [--doc PATH] [--work DIR]

``--list`` prints every section with the command that writes it; ``--only`` runs the scripts of the named
sections. ``{work}`` in the arguments is ``--work`` (default: a temporary folder, removed afterwards), so the
trainer's run is there for ``initialiser-suite``; ``{data}`` is the shared data folder.
"""

from __future__ import annotations

import argparse
import os
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

from annotate import benchdoc  # noqa: E402

ONE_THREAD = (("OMP_NUM_THREADS", "1"),)


@dataclass(frozen=True)
class Bench:
    """One script run: the sections of the document it writes, its arguments, extra environment."""

    sections: tuple[str, ...]
    script: str
    args: tuple[str, ...] = ()
    env: tuple[tuple[str, str], ...] = ()

    def argv(self, work: str, data: str, doc: Path) -> list[str]:
        args = [a.replace("{work}", work).replace("{data}", data) for a in self.args]
        return [f"benchmarks/{self.script}", *args, "--doc", str(doc)]


SEEDS = ",".join(f"static-orbit~{s}" for s in range(5))
#: in the order `make bench` runs them, cheapest first; ``trainer`` before ``initialiser-suite``, which uses its run
BENCHES = (
    Bench(("synth",), "bench_synth.py"),
    Bench(("ingest",), "bench_ingest.py"),
    Bench(("ingest-media",), "bench_ingest_media.py"),
    Bench(("prefilter-masks",), "bench_prefilter_masks.py"),
    Bench(("prefilter-cuts",), "bench_prefilter_cuts.py"),
    Bench(("model-parity", "model-costs"), "bench_model.py"),
    Bench(("mvs-speed",), "bench_mvs.py", ("speed", "--runs", "3")),
    Bench(("mvs-accept",), "bench_mvs.py", ("accept", "middlebury", "icl", "static-orbit", "dynamic-people")),
    Bench(("repro",), "bench_repro.py", ("{data}/instant_ngp_fox/images", "--runs", "3", "--threads", "1,2")),
    Bench(("sfm-scaling",), "bench_sfm.py", ("--clips", "", "--scaling")),
    Bench(("sfm-baselines",), "bench_sfm.py", ("--clips", "default,static-orbit@100,static-orbit@200")),
    Bench(("sfm-seeds",), "bench_sfm.py", ("--clips", SEEDS, "--section", "sfm-seeds")),
    Bench(
        ("initialiser-cost",), "bench_initialiser.py", ("cost", "--frames", "2", "--archs", "tiny,vggt-1b"), ONE_THREAD
    ),
    Bench(
        ("initialiser-stand-in",),
        "bench_initialiser.py",
        ("stand-in", "--work", "{work}/initialiser", "--seeds", "3"),
        ONE_THREAD,
    ),
    Bench(("throughput",), "bench_throughput.py", ("--quick",)),
    Bench(("acceptance",), "bench_acceptance.py", ("--out", "{work}/acceptance")),
    Bench(
        ("trainer",),
        "bench_trainer.py",
        (
            "--work",
            "{work}/trainer",
            "--steps",
            "2000",
            "--seeds",
            "25",
            "--heldout",
            "3",
            "--export",
            "sample/work/export",
        ),
        ONE_THREAD,
    ),
    Bench(
        ("initialiser-suite",),
        "bench_initialiser.py",
        ("suite", "--weights", "{work}/trainer/run", "--pixel-area", "12288", "--work", "{work}/initialiser-suite"),
        ONE_THREAD,
    ),
)
#: sections of docs/benchmarks.md that another command writes
ELSEWHERE = {"quality-loso": "make classifier (annotate classifier fit corpus/corpus.parquet --doc docs/benchmarks.md)"}


def select(only: str | None) -> list[Bench]:
    """The benches that write any of the comma-separated sections of ``only`` (all when None)."""
    if only is None:
        return list(BENCHES)
    names = [n for n in only.split(",") if n]
    known = {s for b in BENCHES for s in b.sections}
    for n in names:
        if n in ELSEWHERE:
            raise SystemExit(f"section {n!r} is written by {ELSEWHERE[n]}, not by a benchmark script")
        if n not in known:
            raise SystemExit(f"unknown section {n!r}; --list shows them")
    return [b for b in BENCHES if set(b.sections) & set(names)]


def show(doc: Path) -> None:
    for b in BENCHES:
        env = "".join(f"{k}={v} " for k, v in b.env)
        print(f"{', '.join(b.sections)}: {env}python {shlex.join(b.argv('{work}', '{data}', doc))}")
    for name, how in ELSEWHERE.items():
        print(f"{name}: {how}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--list", action="store_true", help="print the sections and the commands that write them")
    ap.add_argument("--only", default=None, metavar="SECTION,...", help="run the scripts of these sections only")
    ap.add_argument("--doc", type=Path, default=Path("docs/benchmarks.md"), help="the document the scripts write")
    ap.add_argument("--work", type=Path, default=None, help="work folder for the scripts (kept); default: temporary")
    args = ap.parse_args(argv)
    if args.list:
        show(args.doc)
        return 0
    benches = select(args.only)
    doc = args.doc.resolve()
    marked = benchdoc.section_names(doc.read_text()) if doc.is_file() else []
    unmarked = [s for b in benches for s in b.sections if s not in marked]
    if unmarked:
        print(f"warning: {doc} has no markers for {', '.join(unmarked)}; those tables are printed only", flush=True)
    doc = doc.relative_to(ROOT) if doc.is_relative_to(ROOT) else doc  # the scripts run in ROOT
    work = args.work or Path(tempfile.mkdtemp(prefix="bench-"))
    work.mkdir(parents=True, exist_ok=True)
    data = os.environ.get("ANNOTATE_SHARED_DATA", "../shared/data")
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p)}
    failed = []
    try:
        for b in benches:
            cmd = b.argv(str(work.resolve()), data, doc)
            print(f"\n=== {', '.join(b.sections)}: {shlex.join(cmd)}", flush=True)
            t0 = time.perf_counter()
            rc = subprocess.call([sys.executable, *cmd], cwd=ROOT, env={**env, **dict(b.env)})
            print(f"--- {b.script}: exit {rc}, {time.perf_counter() - t0:.1f} s", flush=True)
            if rc:
                failed.append(", ".join(b.sections))
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    if failed:
        print(f"\nfailed: {'; '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
