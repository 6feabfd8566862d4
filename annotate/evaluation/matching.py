"""Match predicted frames to GT frames, and predicted scene directories to GT scene directories.

Frame rule, in order:
1. Both scenes have ``sources``: a str source matches the GT str source with the same file stem
   (``0001.jpg`` matches ``0001.png``); an int source matches the GT int source with the same value or,
   when the GT sources are file names, the GT frame at that position (GT frames are in source order).
2. Otherwise ``image_names``, compared by file stem.
3. Otherwise by position, when both scenes have the same number of frames.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from stages.common.layout import Scene, is_scene_dir

logger = logging.getLogger(__name__)

SourceKey = str | int


class MatchError(ValueError):
    """Frames or scenes cannot be put in correspondence."""


def _stem(name: str) -> str:
    return Path(str(name)).stem


def _lookup(gt_keys: Sequence[SourceKey], key: SourceKey, gt_names: Sequence[str] = ()) -> int | None:
    """Index of the GT frame that ``key`` names under rule 1, or None. A file-name key that matches no
    GT file-name source is looked up among ``gt_names`` (the GT image names) by stem: a frame folder
    rendered from a video names its files after the GT images."""
    if isinstance(key, bool):  # bool is an int subclass; never a frame index
        return None
    if isinstance(key, int):
        ints = [i for i, g in enumerate(gt_keys) if isinstance(g, int) and not isinstance(g, bool) and g == key]
        if ints:
            return ints[0]
        if all(isinstance(g, str) for g in gt_keys) and 0 <= key < len(gt_keys):
            return key
        return None
    stem = _stem(key)
    hit = next((i for i, g in enumerate(gt_keys) if isinstance(g, str) and _stem(g) == stem), None)
    if hit is None and not any(isinstance(g, str) for g in gt_keys):
        hit = next((i for i, n in enumerate(gt_names) if _stem(n) == stem), None)
    return hit


def _assign(keys: Sequence[SourceKey], gt_keys: Sequence[SourceKey], gt_names: Sequence[str] = ()) -> np.ndarray:
    """(N_gt,) index of the predicted frame for each GT frame, -1 where none; the first claim wins."""
    out = np.full(len(gt_keys), -1, dtype=np.int64)
    for k, key in enumerate(keys):
        g = _lookup(gt_keys, key, gt_names)
        if g is None:
            continue
        if out[g] >= 0:
            logger.warning(
                "predicted frames %d and %d both match GT frame %r; keeping the first", out[g], k, gt_keys[g]
            )
            continue
        out[g] = k
    return out


def match_frames(pred: Scene, gt: Scene) -> np.ndarray:
    """(len(gt),) int: for each GT frame the index of the matching predicted frame, -1 if none."""
    if pred.sources is not None and gt.sources is not None:
        out = _assign(pred.sources, gt.sources, gt.image_names)
        n_unmatched = len(pred) - int((out >= 0).sum())
        if n_unmatched:
            logger.warning("%d of %d predicted frames match no GT source", n_unmatched, len(pred))
        return out
    out = _assign([_stem(n) for n in pred.image_names], [_stem(n) for n in gt.image_names])
    if (out >= 0).any():
        return out
    if len(pred) == len(gt):
        logger.info("no source or image-name match: matching frames by position")
        return np.arange(len(gt))
    raise MatchError(f"cannot match {len(pred)} predicted frames to {len(gt)} GT frames (no sources, names differ)")


def universe_indices(gt: Scene, universe: Sequence[SourceKey] | None) -> np.ndarray:
    """Indices of the GT frames in the evaluation universe (all frames when ``universe`` is None), sorted.
    Universe keys follow the frame rule against the GT's sources (or image names when it has none)."""
    if universe is None:
        return np.arange(len(gt))
    gt_keys: Sequence[SourceKey] = gt.sources if gt.sources is not None else gt.image_names
    idx = {g for key in universe if (g := _lookup(gt_keys, key, gt.image_names)) is not None}
    if len(idx) < len(universe):
        logger.warning("%d of %d universe frames are not in the GT", len(universe) - len(idx), len(universe))
    return np.array(sorted(idx), dtype=np.int64)


# --- scene directories ---------------------------------------------------------------------------


def discover_scenes(path: str | Path) -> dict[str, Path]:
    """{scene dir name: path} for ``path`` itself if it is a scene, else its scene sub-directories."""
    path = Path(path)
    if is_scene_dir(path):
        return {path.name: path}
    if not path.is_dir():
        raise MatchError(f"{path} is not a directory")
    found = {p.name: p for p in sorted(path.iterdir()) if p.is_dir() and is_scene_dir(p)}
    if not found:
        raise MatchError(f"{path} is neither a unified-layout scene nor a folder of them")
    return found


def _meta(path: Path) -> dict[str, object]:
    try:
        meta = json.loads((path / "meta.json").read_text())
    except (OSError, ValueError):
        return {}
    return meta if isinstance(meta, dict) else {}


def scene_aliases(path: Path) -> list[str]:
    """Names a scene may be known by, best first: its dir name, then the name and stem of any source path in
    its meta (``source``, ``source_path``, ``source_dir``), then the folders above its str frame sources."""
    names = [path.name]
    meta = _meta(path)
    for key in ("source", "source_path", "source_dir", "video"):
        v = meta.get(key)
        if isinstance(v, str) and v:
            names += [Path(v).name, Path(v).stem]
    try:
        sources = json.loads((path / "sources.json").read_text())
    except (OSError, ValueError):
        sources = []
    for s in sources[:1] if isinstance(sources, list) else []:
        if isinstance(s, str):
            names += [p.name for p in Path(s).parents if p.name]
    return list(dict.fromkeys(n for n in names if n))


def match_scenes(pred: dict[str, Path], gt: dict[str, Path]) -> list[tuple[str, Path, Path]]:
    """[(clip id = pred dir name, pred path, GT path)] for every predicted scene with a GT scene.

    A single predicted scene against a single GT scene is always a pair. Otherwise each predicted scene
    takes the first of its :func:`scene_aliases` that names exactly one GT scene (by GT dir name or GT
    source folder); unmatched predictions are logged and left out.
    """
    if len(pred) == 1 and len(gt) == 1:
        (name, p), (g,) = next(iter(pred.items())), list(gt.values())
        return [(name, p, g)]
    gt_alias: dict[str, set[str]] = {}
    for gname, gpath in gt.items():
        for alias in [gname, *scene_aliases(gpath)[1:3]]:
            gt_alias.setdefault(alias, set()).add(gname)
    out = []
    for name, p in pred.items():
        hit = next((next(iter(gt_alias[a])) for a in scene_aliases(p) if len(gt_alias.get(a, ())) == 1), None)
        if hit is None:
            logger.warning("prediction %s matches no GT scene; skipped", name)
            continue
        out.append((name, p, gt[hit]))
    return out
