"""``annotate train``: train VGGT-Ω on exported scenes (the unified layout, shards, or ``annotate synth`` output).

``--data ROOT[:weight]`` is repeatable; roots are mixed by weight. Settings come from ``--config train.toml``
(``TrainConfig`` fields; tables ``[sample]``, ``[optim]``, ``[loss]``) and ``--set key=value``. The run folder
holds ``config.json``, ``metrics.jsonl`` and ``checkpoints/step-NNNNNNN/``; ``--resume`` continues from the
newest checkpoint. For several processes, start it with ``torchrun --nproc_per_node N -m annotate.cli train ...``.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def add_parser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "train", help="train VGGT-Ω on exported scenes", description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )  # fmt: skip
    p.add_argument("--data", action="append", required=True, metavar="ROOT[:WEIGHT]", help="a data root (repeatable)")
    p.add_argument("--out", required=True, type=Path, metavar="RUN", help="run folder")
    p.add_argument("--config", "-c", type=Path, help="TOML file of trainer settings")
    p.add_argument("--preset", help="model size: tiny, 200m, 500m, 1b, 10b (default tiny)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE", help="one setting")
    p.add_argument("--resume", action="store_true", help="continue from the run's newest checkpoint")
    p.set_defaults(func=_run)


def _run(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from annotate.trainer.data import TrainerDataError
    from annotate.trainer.model.checkpoint import CheckpointError
    from annotate.trainer.settings import load_train_config, parse_root
    from annotate.trainer.train import train
    from stages.base import ConfigError

    try:
        cfg = load_train_config(args.config, args.overrides, preset=args.preset)
        roots = [parse_root(spec) for spec in args.data]
        for root, _ in roots:
            if not Path(root).exists():
                raise CLIError(f"data root {root} does not exist")
        last = train(cfg, roots, args.out, resume=args.resume)
    except (ConfigError, TrainerDataError, CheckpointError, ValueError) as exc:
        raise CLIError(str(exc)) from exc
    print(last)
    return 0
