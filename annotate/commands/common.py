"""Arguments several sub-commands share: the workdir, given as ``-w/--workdir W`` or as the first
positional argument."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_workdir(parser: argparse.ArgumentParser, help: str = "the pipeline's work directory") -> None:
    """``-w/--workdir W`` and the positional form ``W``; read back with :func:`workdir_of`."""
    parser.add_argument("workdir", nargs="?", metavar="W", help=f"{help} (or -w W)")
    parser.add_argument("-w", "--workdir", dest="workdir_option", metavar="W", help=help)


def workdir_of(args: argparse.Namespace, shift: str | None = None) -> Path:
    """The workdir given either way. With ``-w W`` the first positional argument is the next one:
    argparse gives it to ``workdir`` when the one after is optional, so it moves to ``shift`` (that
    argument's name) when that is unset."""
    from annotate.cli import CLIError

    positional, option = args.workdir, args.workdir_option
    if positional is not None and option is not None:
        if shift is None or getattr(args, shift) is not None:
            raise CLIError("give the workdir once: -w/--workdir W or as the first argument")
        setattr(args, shift, positional)
        positional = None
    value = option if option is not None else positional
    if value is None:
        raise CLIError("which workdir? give -w/--workdir W")
    args.workdir = Path(value)
    return args.workdir
