"""Reading the input list (``videos.txt``): one clip per line, a video file or an image folder.

Blank lines and lines starting with ``#`` are ignored; relative paths resolve against the list
file's directory. The clip id is a uuid5 of the absolute path and a cheap content fingerprint, so it
is the same on every run and machine for the same file, and changes when the file does. A line that
repeats an earlier one keeps its own id (derived from the line number) so that ingest can reject it
as a duplicate with a row of its own.
"""

from __future__ import annotations

import uuid
from pathlib import Path

from stages.base import ClipInput
from stages.ingest.media import quick_fingerprint

CLIP_NAMESPACE = uuid.UUID("6f1c3b52-8d0e-4c59-9a57-2c1d0f7e4a10")


class InputListError(ValueError):
    """The input list itself cannot be read."""


def clip_id_for(source: Path, fingerprint: str, salt: str = "") -> str:
    return str(uuid.uuid5(CLIP_NAMESPACE, f"{source}\n{fingerprint}{salt}"))


def parse_list(path: str | Path) -> list[ClipInput]:
    """Parse a list file into clips, in file order. A path that is itself a video or an image folder
    is accepted as a one-clip list."""
    path = Path(path).expanduser()
    if not path.exists():
        raise InputListError(f"input list {path} does not exist")
    if path.is_dir() or path.suffix.lower() not in (".txt", ".list", ".lst", ""):
        return [_clip(path.resolve(), 1, str(path), None)]
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputListError(f"cannot read input list {path}: {exc}") from exc
    base = path.resolve().parent
    clips: list[ClipInput] = []
    first_line: dict[str, int] = {}
    for line_no, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        src = Path(line).expanduser()
        src = (src if src.is_absolute() else base / src).resolve()
        dup = first_line.get(str(src))
        if dup is None:
            first_line[str(src)] = line_no
        clips.append(_clip(src, line_no, str(path), dup))
    return clips


def _clip(src: Path, line_no: int, list_file: str, duplicate_of: int | None) -> ClipInput:
    fp = quick_fingerprint(src)
    salt = f"\nduplicate-line-{line_no}" if duplicate_of is not None else ""
    return ClipInput(
        clip_id=clip_id_for(src, fp, salt),
        source=str(src),
        line_no=line_no,
        list_file=list_file,
        duplicate_of=duplicate_of,
    )
