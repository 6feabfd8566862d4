"""Throughput end to end: ``annotate run --stage all`` on one long clip and on a 12-clip synthetic corpus, on the
local pool and on Ray, from scratch. Per run it prints frames per second (frames ingested / wall seconds), each
stage's share of the summed task seconds, and CPU use: busy core-seconds of the run's whole process tree
(psutil, sampled every ``--sample`` seconds) over wall seconds, over the whole run and while any clip is in mvs.

Cases: ``long``, KITTI sequence ``kitti_odometry_seq_a`` (51 frames at 640x194, the stages' defaults);
``corpus``, 12 synthetic clips (``static-orbit`` and ``dynamic-people``, seeds 0-5, ``--corpus-frames`` frames
at ``--corpus-size``, the lighter PatchMatch of ``make run``). ``--quick``: a 32-frame ``static-orbit``
image folder at 192x144 with that PatchMatch for the long clip (24 KITTI frames at 256 px fail sfm's
pose-uncertainty check), and 12 clips of 8 frames at 128x96 (most of which sfm rejects at that size). On a
shared machine wall time and CPU use depend on the load (``uptime``): the CPU use is the share the run got.

    python benchmarks/bench_throughput.py [--quick] [--executors local,ray] [--cases long,corpus] [-j 2] [--out DIR]
        [--doc PATH]   (``--doc``: the table goes into section ``throughput`` of PATH)
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import psutil

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from annotate import benchdoc  # noqa: E402
from manifests.parquet_io import read_latest  # noqa: E402
from stages.registry import load_builtin_stages  # noqa: E402

STAGES = ("ingest", "prefilter", "masks", "matches", "sfm", "mvs", "consistency", "quality", "export")
KITTI = "kitti_odometry_seq_a"
#: the lighter PatchMatch of ``configs/sample.toml`` (``make run``)
LIGHT_MVS = "[mvs]\nwindow_radius = 3\nnum_sources = 3\n"


def shared_data() -> Path:
    return Path(os.environ.get("ANNOTATE_SHARED_DATA", ROOT.parent / "shared" / "data"))


class TreeSampler:
    """Cumulative CPU seconds (user + system) of a process and all its descendants, sampled in a thread: per
    process the last reading seen, so a process that exits keeps what it used up to its last sample."""

    def __init__(self, pid: int, every: float) -> None:
        self.root = psutil.Process(pid)
        self.every = every
        self.samples: list[tuple[float, float]] = []  # (unix time, cumulative busy core-seconds)
        self._last: dict[tuple[int, float], float] = {}  # (pid, create time) -> cpu seconds
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, daemon=True)

    def _read(self) -> None:
        try:
            procs = [self.root, *self.root.children(recursive=True)]
        except psutil.NoSuchProcess:
            return
        for p in procs:
            try:
                t = p.cpu_times()
                self._last[(p.pid, p.create_time())] = t.user + t.system
            except (psutil.NoSuchProcess, psutil.AccessDenied, psutil.ZombieProcess):
                continue
        self.samples.append((time.time(), sum(self._last.values())))

    def _loop(self) -> None:
        while not self._stop.is_set():
            self._read()
            self._stop.wait(self.every)

    def __enter__(self) -> TreeSampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def use(self, intervals: list[tuple[float, float]]) -> float | None:
        """Mean cores busy over the union of ``intervals`` (unix seconds), from consecutive samples."""
        busy = span = 0.0
        for (t0, c0), (t1, c1) in zip(self.samples, self.samples[1:], strict=False):
            inside = sum(max(0.0, min(t1, b) - max(t0, a)) for a, b in _union(intervals))
            if inside > 0 and t1 > t0:
                busy += (c1 - c0) * inside / (t1 - t0)
                span += inside
        return busy / span if span > 0 else None


def _union(intervals: list[tuple[float, float]]) -> list[tuple[float, float]]:
    out: list[list[float]] = []
    for a, b in sorted(intervals):
        if out and a <= out[-1][1]:
            out[-1][1] = max(out[-1][1], b)
        else:
            out.append([a, b])
    return [(a, b) for a, b in out]


@dataclass
class Result:
    case: str
    executor: str
    clips: int
    frames: int = 0
    wall: float = 0.0
    cpu: float = 0.0  #: busy core-seconds of the process tree
    mvs_use: float | None = None
    stage_seconds: dict[str, float] = field(default_factory=dict)
    mvs_frame_seconds: float | None = None
    status: dict[str, int] = field(default_factory=dict)


def run_case(case: str, executor: str, inputs: Path, config: Path, workdir: Path, args: argparse.Namespace) -> Result:
    cmd = [sys.executable, "-m", "annotate", "-q", "run", str(inputs), "-w", str(workdir), "--config", str(config)]
    cmd += ["--stage", "all", "--no-progress", "--executor", executor, "-j", str(args.workers)]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}
    print(f"$ {' '.join(cmd[1:])}", flush=True)
    t0 = time.time()
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env)
    with TreeSampler(proc.pid, args.sample) as sampler:
        rc = proc.wait()
    wall = time.time() - t0
    if rc not in (0, 1):
        raise SystemExit(f"annotate run exited {rc}")
    rows = {s: read_latest(workdir, s).to_pylist() for s in STAGES}
    res = Result(case, executor, len(rows["ingest"]), wall=wall)
    res.frames = sum(r.get("n_frames") or 0 for r in rows["ingest"])
    res.cpu = sampler.samples[-1][1] if sampler.samples else 0.0
    res.stage_seconds = {s: sum(r["seconds"] for r in rows[s]) for s in STAGES}
    mvs = [r for r in rows["mvs"] if r["status"] == "ok"]
    spans = [(r["started_at"].timestamp(), r["started_at"].timestamp() + r["seconds"]) for r in rows["mvs"]]
    res.mvs_use = sampler.use(spans)
    if mvs:
        res.mvs_frame_seconds = sum(r["seconds"] for r in mvs) / sum(r["n_frames"] for r in mvs)
    last = rows["export"] or rows["quality"]
    res.status = {"accepted": sum(r["status"] == "ok" for r in last)}
    return res


def table(results: list[Result]) -> str:
    head = "| case | executor | clips | frames | wall s | frames/s | CPU use (cores) | in mvs | mvs s/frame | "
    head += " | ".join(STAGES) + " |"
    lines = [head, "|" + "---|" * (10 + len(STAGES) - 1)]
    for r in results:
        total = sum(r.stage_seconds.values()) or 1.0
        shares = " | ".join(f"{100 * r.stage_seconds[s] / total:.0f} %" for s in STAGES)
        mvs_use = f"{r.mvs_use:.2f}" if r.mvs_use is not None else "–"
        per = f"{r.mvs_frame_seconds:.2f}" if r.mvs_frame_seconds is not None else "–"
        lines.append(
            f"| {r.case} | {r.executor} | {r.clips} | {r.frames} | {r.wall:.0f} | {r.frames / r.wall:.3f} | "
            f"{r.cpu / r.wall:.2f} | {mvs_use} | {per} | {shares} |"
        )
    return "\n".join(lines)


def long_inputs(out: Path, quick: bool) -> tuple[Path, Path]:
    """The long clip's list file and config: KITTI at the ingest defaults, or (``quick``) a 32-frame
    ``static-orbit`` image folder at 192x144 with the lighter PatchMatch."""
    lst = out / "long.txt"
    cfg = out / "long.toml"
    if quick:
        from annotate.synth.writer import synth_clip

        clip = synth_clip(out / "long", "static-orbit", seed=0, n_frames=32, size=(192, 144))
        lst.write_text(f"{clip.frames}\n")
        cfg.write_text(LIGHT_MVS)
    else:
        lst.write_text(f"{shared_data() / KITTI / 'image_l'}\n")
        cfg.write_text("")
    return lst, cfg


def corpus_inputs(out: Path, frames: int, size: tuple[int, int]) -> tuple[Path, Path]:
    """12 rendered clips (``static-orbit`` and ``dynamic-people``, seeds 0-5), their list file and config."""
    from annotate.synth.writer import synth_clip

    videos = []
    for preset in ("static-orbit", "dynamic-people"):
        for seed in range(6):
            clip = synth_clip(out / "corpus", preset, seed=seed, n_frames=frames, size=size, name=f"{preset}-{seed}")
            videos.append(clip.video)
    lst = out / "corpus.txt"
    lst.write_text("".join(f"{v}\n" for v in videos))
    cfg = out / "corpus.toml"
    cfg.write_text(f"[ingest]\nmax_frames = {frames}\n\n{LIGHT_MVS}")
    return lst, cfg


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--quick", action="store_true", help="a 32-frame synthetic long clip, 12 clips of 8 frames")
    ap.add_argument("--cases", default="long,corpus", help="long, corpus or both (comma-separated)")
    ap.add_argument("--executors", default="local,ray", help="local, ray or both (comma-separated)")
    ap.add_argument("-j", "--workers", type=int, default=2, help="local: worker processes; ray: CPUs (default 2)")
    ap.add_argument("--corpus-frames", type=int, default=24, help="frames per corpus clip (default 24)")
    ap.add_argument("--corpus-size", default="320x240", help="corpus frame size WxH (default 320x240)")
    ap.add_argument("--sample", type=float, default=0.5, help="CPU sampling period, seconds (default 0.5)")
    ap.add_argument("--out", type=Path, help="inputs and workdirs (default: a temporary folder)")
    benchdoc.add_argument(ap)
    args = ap.parse_args(argv)
    info = benchdoc.capture(None if argv is None else benchdoc.command_line([sys.argv[0], *argv]), args.doc)
    load_builtin_stages()  # their manifest schemas
    if args.quick:
        args.corpus_frames, args.corpus_size = 8, "128x96"
    size = tuple(int(x) for x in args.corpus_size.split("x"))
    out = args.out or Path(tempfile.mkdtemp(prefix="bench-throughput-"))
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for case in args.cases.split(","):
        if case == "long":
            inputs, config = long_inputs(out, args.quick)
        elif case == "corpus":
            inputs, config = corpus_inputs(out, args.corpus_frames, size)  # type: ignore[arg-type]
        else:
            raise SystemExit(f"unknown case {case!r}: long or corpus")
        for executor in args.executors.split(","):
            workdir = out / f"work-{case}-{executor}"
            if workdir.exists():
                shutil.rmtree(workdir)
            results.append(run_case(case, executor, inputs, config, workdir, args))
            print(table(results[-1:]), flush=True)
    note = (
        f"Load average at the end: {os.getloadavg()[0]:.1f}. CPU use: busy core-seconds of the run's process tree over "
        "wall seconds, over the run and while a clip is in mvs. Shares: of the summed task seconds."
    )
    print(f"\n{info.heading()}\n\n{note}\n\n{table(results)}")
    benchdoc.write(args.doc, "throughput", info, note, table(results))


if __name__ == "__main__":
    main()
