"""The export root: scene names, the completion marker, atomic commits and the sequence list.

Layout of a root: ``scenes/<scene>/`` (the vggt-omega scene root: scenes only), ``shards/``,
``sequence_list.txt`` and the root's other files beside them, and hidden bookkeeping (``.claims/``,
``.export.lock``, staging and replaced directories). Scenes directly under the root ("legacy" scenes) are
still listed and withdrawn, and a clip's legacy scene is removed when the clip is exported into ``scenes/``.

Export tasks may run in parallel worker processes (or on several Ray nodes sharing a file system).
Everything that touches the root's shared state (claiming a scene name, renaming a finished scene into
place, rewriting the sequence list) runs under an exclusive ``fcntl`` lock on ``<export_root>/.export.lock``.
A scene directory is complete when it holds ``export.json`` (written inside the temporary directory before
the rename); the sequence list is derived from the markers, so it can be rebuilt from the directories alone.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import logging
import os
import re
import shutil
import time
import uuid
from collections.abc import Iterator
from pathlib import Path

from stages.common.layout import SEQUENCE_LIST_FILE, write_sequence_list

log = logging.getLogger(__name__)

MARKER_FILE = "export.json"
LOCK_FILE = ".export.lock"
SHARD_DIR = "shards"
SCENE_DIR = "scenes"

#: Folder names too generic to name a scene; the parent folder's name is used instead.
GENERIC_FOLDER_NAMES = frozenset(
    {
        "images", "image", "imgs", "img", "frames", "frame", "rgb", "color", "colour", "input",
        "image_l", "image_r", "image_left", "image_right", "left", "right", "dense", "undistorted",
        "image_0", "image_1", "image_2", "image_3", "cam0", "cam1", "data", "sequence", "video", "videos",
    }
)  # fmt: skip

_UNSAFE = re.compile(r"[^A-Za-z0-9._-]+")
#: Names of entries of the export root itself, never used for a scene.
RESERVED_NAMES = frozenset({SHARD_DIR, SCENE_DIR, SEQUENCE_LIST_FILE, ".claims"})
CLAIM_DIR = ".claims"


class ExportLayoutError(RuntimeError):
    """The export root cannot be written (name clash that cannot be resolved, bad marker)."""


def scene_root(root: Path) -> Path:
    """The directory of an export root that holds its scenes (the path to give vggt-omega's loader)."""
    return root / SCENE_DIR


def scene_path(root: Path, name: str) -> Path:
    """Where scene ``name`` of an export root is written."""
    return scene_root(root) / name


def base_scene_name(source: str | Path) -> str:
    """A readable scene name for a source: a video's file stem, an image folder's name, or the parent
    folder's name when the folder is generically named (``strecha_fountain_p11/images`` ->
    ``strecha_fountain_p11``). Characters outside ``[A-Za-z0-9._-]`` become ``_``."""
    p = Path(source)
    if p.suffix and not p.is_dir():
        raw = p.stem
    else:
        raw = p.name
        parent = p
        while raw.lower() in GENERIC_FOLDER_NAMES and parent.parent != parent:
            parent = parent.parent
            raw = parent.name
    name = _UNSAFE.sub("_", raw).strip("._-") or "scene"
    return f"{name}_scene" if name in RESERVED_NAMES else name


@contextlib.contextmanager
def export_lock(root: Path) -> Iterator[None]:
    """Hold the exclusive lock of an export root (blocking)."""
    root.mkdir(parents=True, exist_ok=True)
    with open(root / LOCK_FILE, "a+") as fh:
        fcntl.flock(fh.fileno(), fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh.fileno(), fcntl.LOCK_UN)


def read_marker(scene_dir: Path) -> dict | None:
    """The completion marker of a scene directory, or None when the directory is not a complete export."""
    try:
        return json.loads((scene_dir / MARKER_FILE).read_text())
    except (FileNotFoundError, NotADirectoryError, json.JSONDecodeError):
        return None


def claim_scene_name(root: Path, base: str, clip_id: str) -> str:
    """The scene name for ``clip_id``: ``base`` unless another clip holds it, then ``base-<clip id
    prefix>`` (longer prefixes on a further clash). A name is held by a claim file
    (``.claims/<name>``, holding the clip id) written here, so two parallel tasks never pick the same
    name, and a clip keeps its name across reruns. Call under :func:`export_lock`."""
    claims = root / CLAIM_DIR
    claims.mkdir(parents=True, exist_ok=True)
    short = clip_id.replace("-", "")
    for name in [base] + [f"{base}-{short[:n]}" for n in (8, 12, 32)]:
        claim = claims / name
        if claim.is_file():
            if claim.read_text().strip() == clip_id:
                return name
            continue
        taken = False
        for d in (scene_path(root, name), root / name):
            marker = read_marker(d)
            taken |= d.exists() and (marker is None or marker.get("clip_id") != clip_id)
        if taken:
            continue  # a directory nobody claimed (written by hand, or by an older tool): leave it alone
        claim.write_text(clip_id + "\n")
        return name
    raise ExportLayoutError(f"cannot find a free scene name for clip {clip_id} under {root} (base {base!r})")


def staging_dir(root: Path) -> Path:
    """A fresh hidden directory under the export root for building one scene (same file system, so
    the final rename is atomic)."""
    d = root / f".staging-{uuid.uuid4().hex[:12]}"
    d.mkdir(parents=True)
    return d


def commit_scene(staged: Path, root: Path, name: str) -> Path:
    """Rename a fully written scene directory into place as ``scenes/<name>``, replacing an older export
    of the same clip (moved aside to a hidden directory of the root first, so the scene root never holds
    anything but scenes), and remove the clip's legacy scene ``<root>/<name>``. Call under
    :func:`export_lock`; readers see either the old or the new directory, never a mix. Returns the target."""
    target = scene_path(root, name)
    target.parent.mkdir(parents=True, exist_ok=True)
    old = root / f".trash-{name}-{uuid.uuid4().hex[:8]}"
    if target.exists():
        os.replace(target, old)
    os.replace(staged, target)
    shutil.rmtree(old, ignore_errors=True)
    clip_id = (read_marker(target) or {}).get("clip_id")
    legacy = read_marker(root / name)
    if name not in RESERVED_NAMES and legacy is not None and legacy.get("clip_id") == clip_id:
        shutil.rmtree(root / name, ignore_errors=True)
    return target


def withdraw_scenes(root: Path, clip_ids: set[str]) -> list[str]:
    """Remove the exported scenes (and their shards) of ``clip_ids`` from the export root and rebuild
    the sequence list; the clips keep their name claims. Call under :func:`export_lock`. Returns the
    names removed. Each scene is first renamed out of the listing, so a reader never sees half of one."""
    removed = []
    dirs = [scene_path(root, n) for n in complete_scenes(root)] + [root / n for n in legacy_scenes(root)]
    for d in dirs:
        name = d.name
        marker = read_marker(d) or {}
        if marker.get("clip_id") not in clip_ids:
            continue
        trash = root / f".{name}.old-{uuid.uuid4().hex[:8]}"
        os.replace(d, trash)
        for rel in marker.get("shards", []):
            (root / rel).unlink(missing_ok=True)
        shutil.rmtree(trash, ignore_errors=True)
        removed.append(name)
    if removed:
        rebuild_sequence_list(root)
    return removed


def sweep_stale(root: Path, max_age_s: float = 86400.0) -> int:
    """Delete staging and replaced directories older than ``max_age_s`` (left by killed workers).
    Call under :func:`export_lock`. Returns how many were removed."""
    now, n = time.time(), 0
    for p in root.glob(".*"):
        stale = p.name.startswith((".staging-", ".trash-")) or ".old-" in p.name
        if not stale:
            continue
        try:  # a worker outside the lock may rename its own staging directory meanwhile
            old = p.is_dir() and now - p.stat().st_mtime > max_age_s
        except FileNotFoundError:
            continue
        if old:
            shutil.rmtree(p, ignore_errors=True)
            n += 1
    return n


def _marked_dirs(d: Path) -> list[str]:
    if not d.is_dir():
        return []
    return sorted(
        p.name for p in d.iterdir() if p.is_dir() and not p.name.startswith(".") and read_marker(p) is not None
    )


def complete_scenes(root: Path) -> list[str]:
    """Names of the complete scene directories under ``<root>/scenes`` (those with a marker), sorted."""
    return _marked_dirs(scene_root(root))


def legacy_scenes(root: Path) -> list[str]:
    """Names of the complete scenes directly under ``root`` (a root written before ``scenes/``), sorted."""
    return [n for n in _marked_dirs(root) if n not in RESERVED_NAMES]


def listed_scenes(root: Path) -> list[str]:
    """The scenes a root's sequence list names: those under ``scenes/``, and the legacy scenes of clips
    not yet exported again when the root has no ``scenes/`` directory at all."""
    return complete_scenes(root) if scene_root(root).is_dir() else legacy_scenes(root)


def rebuild_sequence_list(root: Path) -> Path:
    """Rewrite ``<root>/sequence_list.txt`` from the complete scenes present, atomically. Call under
    :func:`export_lock` (the temp file name is shared)."""
    names = listed_scenes(root)
    path = write_sequence_list(root, names)
    log.debug("%s: %d scene(s) in %s", root, len(names), SEQUENCE_LIST_FILE)
    return path
