"""``annotate status -w W``: per stage in DAG order, ok / rejected / failed counts, time spent, and the top
reasons of rejected and failed rows grouped by reason code, and why the sfm initialiser ran."""

from __future__ import annotations

import argparse
import json

from annotate.commands.common import add_workdir, workdir_of
from manifests.inspect import initialiser_use, stage_status, stages_in


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("status", help="per-stage counts and top reasons (by code) of a workdir")
    add_workdir(p)
    p.add_argument(
        "--plugin", dest="plugins", action="append", default=[], metavar="MODULE", help="import MODULE's stages"
    )
    p.add_argument("--top", type=int, default=5, metavar="N", help="reason codes listed per stage (default 5)")
    p.add_argument(
        "--json",
        action="store_true",
        help='print {"<stage>": {"ok": n, "rejected": n, "failed": n, "seconds": s, "reasons": [{"code", '
        '"status", "count", "example"}, ...]}} in DAG order',
    )
    p.set_defaults(func=status)


def dag_order(plugins: list[str]) -> list[str]:
    """The built-in stages and those of ``plugins``, upstream first."""
    from stages.registry import load_builtin_stages, load_plugins, registered

    load_builtin_stages()
    load_plugins(plugins)
    return list(registered(plugins))


def status(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError

    workdir = workdir_of(args)
    if not (workdir / "manifests").is_dir():
        raise CLIError(f"{workdir} has no manifests (not an annotate workdir, or nothing has run yet)")
    from stages.registry import DAGError

    try:
        order = dag_order(args.plugins)
    except DAGError as exc:
        raise CLIError(str(exc)) from exc
    stats = [stage_status(workdir, s, top=args.top) for s in stages_in(workdir, order)]
    if args.json:
        out = {
            s.stage: {
                "ok": s.ok,
                "rejected": s.rejected,
                "failed": s.failed,
                "seconds": s.seconds,
                "reasons": [
                    {"code": r.code, "status": r.status, "count": r.count, "example": r.example} for r in s.top_reasons
                ],
            }
            for s in stats
        }
        if "sfm" in out:
            out["sfm"]["initialiser"] = initialiser_use(workdir)
        print(json.dumps(out))
        return 0
    print(f"{'stage':<12} {'ok':>6} {'rejected':>9} {'failed':>7} {'seconds':>10}")
    for s in stats:
        print(f"{s.stage:<12} {s.ok:>6} {s.rejected:>9} {s.failed:>7} {s.seconds:>10.1f}")
    reasons = [(s.stage, r) for s in stats for r in s.top_reasons]
    if reasons:
        print("top reasons:")
        width = max(len(r.code or "-") for _, r in reasons)
        for stage, r in reasons:
            print(f"  {stage:<12} {r.status:<8} x{r.count:<5} {r.code or '-':<{width}}  {r.example}")
    used = initialiser_use(workdir)
    if used:
        print("sfm initialiser (why it ran: clips by status):")
        for why, by_status in sorted(used.items()):
            print(f"  {why:<20} " + ", ".join(f"{k} {v}" for k, v in sorted(by_status.items())))
    return 0
