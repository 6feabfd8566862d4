"""``annotate status WORKDIR``: per stage ok / rejected / failed counts, time spent, top reasons."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from manifests.inspect import stage_status, stages_in


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="per-stage counts and top failure reasons of a workdir")
    p.add_argument("workdir")
    p.add_argument(
        "--json", action="store_true", help='print {"<stage>": {"ok": n, "rejected": n, "failed": n, "seconds": s}}'
    )
    p.set_defaults(func=status)


def status(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError

    workdir = Path(args.workdir)
    if not (workdir / "manifests").is_dir():
        raise CLIError(f"{workdir} has no manifests (not an annotate workdir, or nothing has run yet)")
    stats = [stage_status(workdir, s) for s in stages_in(workdir)]
    if args.json:
        print(
            json.dumps(
                {s.stage: {"ok": s.ok, "rejected": s.rejected, "failed": s.failed, "seconds": s.seconds} for s in stats}
            )
        )
        return 0
    print(f"{'stage':<12} {'ok':>6} {'rejected':>9} {'failed':>7} {'seconds':>10}")
    for s in stats:
        print(f"{s.stage:<12} {s.ok:>6} {s.rejected:>9} {s.failed:>7} {s.seconds:>10.1f}")
    for s in stats:
        for reason, n in s.top_failures:
            print(f"  {s.stage} failed x{n}: {reason}")
        for reason, n in s.top_rejections:
            print(f"  {s.stage} rejected x{n}: {reason}")
    return 0
