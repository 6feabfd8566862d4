"""Marked sections of ``docs/benchmarks.md``, written by the command that measures them.

A section is the text between ``<!-- NAME:begin -->`` and ``<!-- NAME:end -->``. :func:`write` replaces it by a
heading line (the exact command, the machine, torch, the git commit, the date and the load average when the
run started, all from :func:`capture`) and the run's Markdown; the text outside the markers is left as it is.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib.metadata
import logging
import os
import platform
import re
import shlex
import subprocess
import sys
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

REPO = Path(__file__).resolve().parents[1]
DOC = Path("docs/benchmarks.md")
#: environment variables that change a benchmark's figures, written before the command when they are set
ENV_KEYS = ("OMP_NUM_THREADS", "CUDA_VISIBLE_DEVICES")
_NAME = r"[a-z0-9][a-z0-9-]*"
_MARKER = re.compile(rf"<!-- ({_NAME}):(begin|end) -->")


def markers(name: str) -> tuple[str, str]:
    """The begin and end marker lines of section ``name`` (lower case, digits and dashes)."""
    if not re.fullmatch(_NAME, name):
        raise ValueError(f"section name {name!r}: lower-case letters, digits and dashes")
    return f"<!-- {name}:begin -->", f"<!-- {name}:end -->"


def section_names(text: str) -> list[str]:
    """Names of the sections of ``text`` that have both markers, in the order of their begin markers."""
    found = [(m.group(1), m.group(2)) for m in _MARKER.finditer(text)]
    ends = {n for n, kind in found if kind == "end"}
    return list(dict.fromkeys(n for n, kind in found if kind == "begin" and n in ends))


def splice(doc: Path, name: str, body: str) -> bool:
    """Replace the text between section ``name``'s markers in ``doc`` by ``body`` (one newline each side).

    Returns False, with a warning, when ``doc`` is missing or lacks either marker; raises ValueError when a
    marker occurs more than once or the end marker comes first. Splicing the same body twice gives the same
    file."""
    begin, end = markers(name)
    if not doc.is_file():
        log.warning("%s does not exist: section %r not written", doc, name)
        return False
    text = doc.read_text(encoding="utf-8")
    if begin not in text or end not in text:
        missing = " and ".join(m for m in (begin, end) if m not in text)
        log.warning("%s has no %s: section %r not written", doc, missing, name)
        return False
    if text.count(begin) > 1 or text.count(end) > 1:
        raise ValueError(f"{doc}: section {name!r} is marked more than once")
    a, b = text.index(begin) + len(begin), text.index(end)
    if b < a:
        raise ValueError(f"{doc}: {end} comes before {begin}")
    doc.write_text(text[:a] + "\n" + body.strip("\n") + "\n" + text[b:], encoding="utf-8")
    return True


def command_line(argv: Sequence[str] | None = None) -> str:
    """The command that started this process as a user types it: ``python`` and the script's path relative to
    the repository, after the :data:`ENV_KEYS` that are set."""
    argv = list(sys.argv if argv is None else argv)
    script = Path(argv[0]).resolve() if argv else None
    if script is not None and script.is_relative_to(REPO):
        argv[0] = str(script.relative_to(REPO))
    env = [f"{k}={shlex.quote(os.environ[k])}" for k in ENV_KEYS if k in os.environ]
    return " ".join([*env, "python", shlex.join(argv)])


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def _ram_gib() -> float:
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal:"):
                return int(line.split()[1]) / 2**20  # kB
    except OSError:
        pass
    return os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES") / 2**30


def _gpu() -> str | None:
    """The first CUDA device's name when this process has torch loaded and a GPU (torch is not imported here)."""
    torch = sys.modules.get("torch")
    if torch is None or not torch.cuda.is_available():
        return None
    return f"{torch.cuda.device_count()} × {torch.cuda.get_device_name(0)}"


def machine() -> str:
    """CPU model, cores, memory and (when this process uses one) the GPU."""
    gpu = _gpu()
    return f"{_cpu_model()}, {os.cpu_count()} cores, {_ram_gib():.0f} GiB RAM" + (f", GPU {gpu}" if gpu else "")


def torch_version() -> str:
    try:
        return importlib.metadata.version("torch")
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _git(*args: str) -> str | None:
    try:
        done = subprocess.run(["git", *args], cwd=REPO, capture_output=True, text=True, timeout=30, check=True)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip()


def git_commit(doc: Path | None = None) -> str:
    """Short hash of HEAD, with "+ changes" when tracked files other than ``doc`` differ from it."""
    head = _git("rev-parse", "--short", "HEAD")
    if head is None:
        return "unknown"
    status = _git("status", "--porcelain", "--untracked-files=no") or ""
    changed = {(REPO / line[3:]).resolve() for line in status.splitlines()}
    changed.discard(Path(doc).resolve() if doc is not None else None)
    return head + (" + changes" if changed else "")


@dataclass(frozen=True)
class RunInfo:
    """What the heading of a section says about its run, taken when the run starts."""

    command: str
    commit: str
    date: str  #: ISO date
    load: float  #: 1-minute load average

    def heading(self) -> str:
        return (
            f"Command: `{self.command}`. Machine: {machine()}; torch {torch_version()}. Commit `{self.commit}`. "
            f"Date: {self.date}. Load average at the start: {self.load:.1f}."
        )


def capture(command: str | None = None, doc: Path | None = None) -> RunInfo:
    """The run's command (default :func:`command_line`), commit, date and load average, at its start."""
    return RunInfo(command or command_line(), git_commit(doc), dt.date.today().isoformat(), os.getloadavg()[0])


def write(doc: Path | None, name: str, info: RunInfo, *blocks: str) -> bool:
    """Section ``name`` of ``doc`` := ``info``'s heading, then ``blocks`` (Markdown), a blank line apart.
    Nothing when ``doc`` is None; False (and a warning) when the doc lacks the section's markers."""
    if doc is None:
        return False
    body = "\n\n".join([info.heading(), *(b.strip("\n") for b in blocks if b.strip())])
    return splice(doc, name, body)


def table(header: Sequence[str], rows: Iterable[Sequence[object]]) -> str:
    """A Markdown table; cells are written with ``str``, a ``|`` in one escaped."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in row) + " |" for row in rows]
    return "\n".join(lines)


def add_argument(parser: argparse.ArgumentParser) -> None:
    """``--doc PATH``: write the run's section(s) of that document."""
    parser.add_argument(
        "--doc",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"write this run's table(s) into PATH's marked sections ({DOC})",
    )
