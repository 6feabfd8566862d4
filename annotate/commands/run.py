"""``annotate run``: run stages over an input list, resuming from the workdir's manifests."""

from __future__ import annotations

import argparse
import json
import logging
import os
import signal
import sys
from pathlib import Path

from annotate.inputs import InputListError, parse_list
from annotate.pipeline import configured_pipeline, load_run_config, make_executor, select, single_threaded
from annotate.runner.driver import Driver, WorkdirLocked, workdir_lock
from stages.base import ConfigError
from stages.registry import DAGError

log = logging.getLogger("annotate.run")

DEFAULT_WORKDIR = "annotate_work"


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run",
        help="run pipeline stages over a list of videos / image folders",
        description="Run stages over INPUT (a list file with one video or image folder per line, or a single "
        "video / folder). Rerunning the same command resumes: finished work is skipped, failed rows retried. "
        "Exit status: 0 when every task ended ok or rejected, 1 when a clip failed with an error, 2 for a usage error.",
    )
    p.add_argument("input", help="videos.txt (one path per line, # comments) or a single video / image folder")
    p.add_argument("--stage", default="all", help="all | NAME | A,B | NAME+ (NAME and downstream); default all")
    p.add_argument("--workdir", "-w", default=DEFAULT_WORKDIR, help=f"output folder (default ./{DEFAULT_WORKDIR})")
    p.add_argument("--config", "-c", help="TOML file: one [stage] table of settings per stage, plugins = [...]")
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="STAGE.KEY=VALUE",
        help="override one stage setting (repeatable)",
    )
    p.add_argument(
        "--plugin",
        dest="plugins",
        action="append",
        default=[],
        metavar="MODULE",
        help="import MODULE, which registers extra stages (repeatable)",
    )
    p.add_argument(
        "--export-dir", metavar="DIR", help="export stage: where scenes and shards go (default <workdir>/export)"
    )
    p.add_argument("--executor", choices=("local", "ray"), default="local")
    p.add_argument(
        "--workers",
        "-j",
        type=int,
        default=min(4, os.cpu_count() or 1),
        help="local: worker processes (0 = run in this process); ray: CPUs of a new local instance",
    )
    p.add_argument(
        "--cpus",
        type=float,
        metavar="N",
        help="local: CPUs the tasks in flight may ask for together (a stage's threads count as its CPUs; "
        "default: this machine's)",
    )
    p.add_argument(
        "--memory-gb",
        type=float,
        metavar="GB",
        help="local: memory the tasks in flight may ask for together (default: this machine's)",
    )
    p.add_argument(
        "--reproducible",
        action="store_true",
        help="run every stage on one thread (the local pool still adds idle CPUs to stages whose output does "
        "not depend on their threads): two runs write byte-identical outputs (a batch loses little: the local "
        "pool runs one such task per CPU)",
    )
    p.add_argument("--ray-address", help="address of a running Ray cluster (e.g. auto); default: start a local one")
    p.add_argument(
        "--flush-seconds",
        type=float,
        default=5.0,
        help="write finished rows to the manifest at least this often (0 = after every clip)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bars or progress log lines")
    p.add_argument(
        "--progress-interval",
        type=float,
        default=30.0,
        metavar="SECONDS",
        help="when stderr is not a terminal: log a progress line per stage this often (default 30)",
    )
    p.add_argument("--json", action="store_true", help="print the run summary as JSON")
    p.set_defaults(func=run)


def _terminate(signum, frame):  # SIGTERM behaves like Ctrl-C: flush finished rows, then stop
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError

    try:
        overrides = list(args.overrides)
        if getattr(args, "export_dir", None):  # a quoted TOML string: the path is never re-parsed as a number
            overrides.append(f"export.export_dir={json.dumps(str(Path(args.export_dir).resolve()))}")
        config = load_run_config(args.config, overrides, args.plugins)
        pipeline = configured_pipeline(config)
        if args.reproducible:
            pipeline = single_threaded(pipeline)
        selected = select(args.stage, pipeline)
        clips = parse_list(args.input)
    except (ConfigError, DAGError, InputListError, ValueError) as exc:
        raise CLIError(str(exc)) from exc
    for flag, value in (("--cpus", args.cpus), ("--memory-gb", args.memory_gb)):
        if value is not None and not value > 0:
            raise CLIError(f"{flag} must be positive, got {value}")
    workdir = Path(args.workdir).resolve()
    if not clips:
        raise CLIError(f"{args.input} lists no clips")
    previous = signal.signal(signal.SIGTERM, _terminate)
    try:
        with workdir_lock(workdir):
            executor = make_executor(
                args.executor, args.workers, args.ray_address, verbosity=-1, cpus=args.cpus, memory_gb=args.memory_gb
            )
            try:
                driver = Driver(
                    pipeline,
                    selected,
                    workdir,
                    executor,
                    progress=not args.no_progress,
                    progress_interval=args.progress_interval,
                    flush_seconds=args.flush_seconds,
                )
                summary = driver.run(clips)
            finally:
                executor.close()
    except WorkdirLocked as exc:
        raise CLIError(str(exc)) from exc
    finally:
        signal.signal(signal.SIGTERM, previous)
    failed = {stage: c["failed"] for stage, c in summary.counts.items() if c.get("failed")}
    if args.json:
        print(json.dumps({**summary.as_dict(), "failed": sum(failed.values())}, indent=1))
        return 1 if failed else 0
    for clip_id, why in list(summary.blocked.items())[:10]:
        print(f"  not started {clip_id[:8]}: {why}", file=sys.stderr)
    sys.stderr.flush()
    if summary.tasks_run == 0:
        print(f"nothing to do: {len(clips)} clip(s) up to date for stage(s) {', '.join(selected)} in {workdir}")
        return 0
    print(f"ran {summary.tasks_run} task(s) in {summary.seconds:.1f} s over {len(clips)} clip(s) -> {workdir}")
    for stage in selected:
        c = summary.counts.get(stage)
        if c:
            print(f"  {stage:<12} ok={c['ok']:<5} rejected={c['rejected']:<5} failed={c['failed']}")
    if not failed:
        return 0
    where = ", ".join(f"{stage} {n}" for stage, n in failed.items())
    print(
        f"FAILED: {sum(failed.values())} clip(s) stopped on an error ({where}); "
        f"`annotate status -w {workdir}` lists them, rerunning the same command retries them"
    )
    return 1
