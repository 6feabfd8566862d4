"""``annotate config show [STAGE]``: every setting of every stage (or of one) with its type, default and
doc, at the values ``--config`` / ``--set`` give; ``--toml`` prints a complete ``--config`` file,
``--markdown`` the text of docs/configuration.md."""

from __future__ import annotations

import argparse


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("config", help="show every stage setting: type, default, doc; as text, TOML or Markdown")
    cs = p.add_subparsers(dest="config_command", metavar="ACTION", required=True)
    show = cs.add_parser("show", help="list the settings (of one STAGE, or of all)")
    show.add_argument("stage", nargs="?", help="only this stage")
    form = show.add_mutually_exclusive_group()
    form.add_argument("--toml", action="store_true", help="print a complete --config file")
    form.add_argument("--markdown", action="store_true", help="print docs/configuration.md (defaults only)")
    show.add_argument("--config", "-c", help="TOML file whose values to show (as annotate run reads it)")
    show.add_argument(
        "--set", dest="overrides", action="append", default=[], metavar="STAGE.KEY=VALUE", help="override a setting"
    )
    show.add_argument("--plugin", dest="plugins", action="append", default=[], metavar="MODULE", help="extra stages")
    show.set_defaults(func=show_settings)


def show_settings(args: argparse.Namespace) -> int:
    from annotate.cli import CLIError
    from annotate.pipeline import configured_pipeline, load_run_config
    from annotate.settings import render_markdown, render_text, render_toml
    from stages.base import ConfigError
    from stages.registry import DAGError

    try:
        pipeline = configured_pipeline(load_run_config(args.config, args.overrides, args.plugins))
    except (ConfigError, DAGError, ValueError) as exc:
        raise CLIError(str(exc)) from exc
    if args.stage is not None:
        if args.stage not in pipeline:
            raise CLIError(f"unknown stage {args.stage!r}; stages are: {', '.join(pipeline)}")
        pipeline = {args.stage: pipeline[args.stage]}
    render = render_markdown if args.markdown else render_toml if args.toml else render_text
    print(render(pipeline), end="")
    return 0
