"""The ``annotate`` command line. Each sub-command lives in ``annotate/commands/<name>.py`` and
exposes ``add_parser(subparsers)``, which registers its parser and sets ``func(args) -> int``."""

from __future__ import annotations

import argparse
import importlib
import logging
import os
import sys
from collections.abc import Sequence

from annotate import __version__
from annotate.logging_setup import setup_logging

#: Sub-command modules, in the order ``annotate --help`` lists them.
COMMANDS = (
    "run",
    "status",
    "report",
    "view",
    "manifest",
    "config",
    "synth",
    "gt",
    "eval",
    "classifier",
    "train",
    "selfsup",
    "predict",
)


class CLIError(Exception):
    """A user error that the CLI reports in one line, exit status 2."""


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="annotate",
        description="Turn videos and image folders into 3D reconstruction training labels.",
    )
    parser.add_argument("--version", action="version", version=f"annotate {__version__}")
    _add_verbosity(parser, default=True)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMANDS:
        importlib.import_module(f"annotate.commands.{name}").add_parser(sub)
    for command in _subparsers(parser):
        _add_verbosity(command, default=False)
    return parser


def _add_verbosity(parser: argparse.ArgumentParser, *, default: bool) -> None:
    """``-v``/``-q``. On the sub-commands (``default`` False) they set nothing unless given, so that
    ``annotate -v run ...`` and ``annotate run ... -v`` both count."""
    kw = {} if default else {"default": argparse.SUPPRESS}
    parser.add_argument("-v", "--verbose", action="count", help="more logging (-vv for debug)", **({"default": 0} | kw))
    parser.add_argument("-q", "--quiet", action="store_true", help="only warnings and errors", **kw)


def _subparsers(parser: argparse.ArgumentParser) -> list[argparse.ArgumentParser]:
    """Every sub-command's parser, nested ones (``manifest show``) included."""
    found = []
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in dict.fromkeys(action.choices.values()):  # aliases map to the same parser once
                found.append(child)
                found.extend(_subparsers(child))
    return found


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    setup_logging(verbosity=-1 if args.quiet else args.verbose)
    try:
        rc = int(args.func(args) or 0)
        sys.stdout.flush()  # here, not at interpreter exit, so that a closed pipe is handled below
        return rc
    except CLIError as exc:
        logging.getLogger("annotate").error("%s", exc)
        return 2
    except KeyboardInterrupt:
        logging.getLogger("annotate").warning("interrupted; rerun the same command to resume")
        return 130
    except BrokenPipeError:
        # the reader of stdout went away (``annotate manifest show ... | head``): stop quietly, and point
        # stdout at /dev/null so that the interpreter's final flush does not raise again
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
        return 141  # 128 + SIGPIPE, as a shell reports it


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
