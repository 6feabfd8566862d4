"""``annotate selfsup``: self-supervised training of VGGT-Ω on the ingested frames of pipeline workdirs.

Student and EMA teacher start from ``--init`` (a run folder or checkpoint of ``annotate train``). Every clip
ingested under ``--workdir W`` counts, rejected clips included. Settings: ``SelfSupConfig`` fields through
``--set key=value`` (``steps``, ``momentum``, ``pixel_area``, ``optim.lr`` ...).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "selfsup", help="self-supervised VGGT-Ω training on unlabelled frames", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument("--init", required=True, help="supervised run folder or checkpoint")
    p.add_argument("--workdir", "-w", action="append", required=True, type=Path, help="a pipeline workdir (repeatable)")
    p.add_argument("--out", required=True, type=Path, metavar="RUN")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--resume", action="store_true")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from annotate.trainer.model.checkpoint import CheckpointError
    from annotate.trainer.selfsup import SelfSupConfig, train_selfsup
    from annotate.trainer.settings import build_config
    from stages.base import ConfigError

    try:
        cfg = build_config(SelfSupConfig, None, args.overrides, init_from=args.init)
        print(train_selfsup(cfg, args.workdir, args.out, resume=args.resume))
    except (ConfigError, CheckpointError, ValueError) as exc:
        raise CLIError(str(exc)) from exc
    return 0
