"""Gather the exported scene of one clip from the upstream geometry stages.

The deepest geometry stage that ran gives the scene (consistency > mvs > sfm): its frames, cameras and
labels. Images, depths and masks are taken from the deepest stage that has them, by frame name, so a
stage that writes only what it adds still exports completely. Frames are renamed ``00000.<ext>`` ... in
the order of the deepest scene; ``sources`` maps each to its source file name or frame index.
"""

from __future__ import annotations

import json
import logging
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from stages.base import StageContext, StageError
from stages.common.layout import LayoutError, Scene, is_scene_dir, read_scene

log = logging.getLogger(__name__)

#: Geometry stages whose ``scene/`` can be exported, deepest first.
GEOMETRY_STAGES = ("consistency", "mvs", "sfm")


class ExportInputError(StageError):
    """The upstream scenes are missing, unreadable or disagree about their frames."""

    code = "missing_upstream"


@dataclass
class Assembled:
    """The scene to export (``image_names`` already renamed) and facts about where it came from."""

    scene: Scene
    geometry_stage: str
    upstream_names: list[str]  # the upstream (ingest) frame name of each exported frame
    masks_from: str | None  # "consistency" | "depth>0" | "depth>0 and not movable" | None


def _scenes(ctx: StageContext) -> list[tuple[str, Path]]:
    out = []
    for stage in GEOMETRY_STAGES:
        d = ctx.upstream_dirs.get(stage)
        if d is not None and is_scene_dir(d / "scene"):
            out.append((stage, d / "scene"))
    return out


def _by_name(scene: Scene, names: list[str], what: str, where: str) -> list[int]:
    pos = {n: i for i, n in enumerate(scene.image_names)}
    missing = [n for n in names if n not in pos]
    if missing:
        raise ExportInputError(f"{where}: {what} lack frames {missing[:3]} of the exported scene")
    return [pos[n] for n in names]


def _ingest_sources(ctx: StageContext, names: list[str]) -> list[str | int] | None:
    d = ctx.upstream_dirs.get("ingest")
    if d is None or not (d / "frames.json").is_file():
        return None
    by_name = {e["name"]: e["source"] for e in json.loads((d / "frames.json").read_text())}
    return [by_name.get(n, n) for n in names]


def _movable(ctx: StageContext, names: list[str]) -> np.ndarray | None:
    d = ctx.upstream_dirs.get("masks")
    if d is None or not (d / "masks").is_dir():
        return None
    out = []
    for n in names:
        m = cv2.imread(str(d / "masks" / (Path(n).stem + ".png")), cv2.IMREAD_GRAYSCALE)
        if m is None:
            return None  # masks is optional input: a clip it skipped frames of is exported without it
        out.append(m > 127)
    return np.stack(out)


def assemble(ctx: StageContext, image_ext: str) -> Assembled:
    """Read the upstream scenes of a clip into the scene to export. Raises :class:`ExportInputError`."""
    found = _scenes(ctx)
    if not found:
        raise ExportInputError(f"no upstream scene/ among {list(GEOMETRY_STAGES)} in {sorted(ctx.upstream_dirs)}")
    geometry_stage, top_dir = found[0]
    try:
        loaded = [(s, d, read_scene(d)) for s, d in found]
    except LayoutError as exc:
        raise ExportInputError(str(exc)) from exc
    top = loaded[0][2]
    names = list(top.image_names)

    def pick(attr: str) -> tuple[str, np.ndarray | list] | None:
        for stage, d, sc in loaded:
            value = getattr(sc, attr)
            if value is not None:
                idx = _by_name(sc, names, attr, str(d))
                return stage, (np.asarray(value)[idx] if attr != "images" else [value[i] for i in idx])
        return None

    images = pick("images")
    if images is None:
        raise ExportInputError(f"{top_dir}: no upstream scene has images/")
    depth_pick, mask_pick = pick("depths"), pick("masks")
    depths = None if depth_pick is None else np.asarray(depth_pick[1], dtype=np.float32)
    masks, masks_from = None, None
    if mask_pick is not None:
        masks, masks_from = np.asarray(mask_pick[1], dtype=bool), mask_pick[0]
    elif depths is not None:
        masks, masks_from = depths > 0, "depth>0"
        movable = _movable(ctx, names)
        if movable is not None and movable.shape == masks.shape:
            masks, masks_from = masks & ~movable, "depth>0 and not movable"
    if depths is not None:
        ok = np.isfinite(depths) & (depths > 0)
        if masks is not None:
            ok &= masks
            masks = masks & ok  # a valid pixel always has a depth: the trainer can trust either
        depths = np.where(ok, depths, 0).astype(np.float32)
    sources = top.sources if top.sources is not None else _ingest_sources(ctx, names)
    if sources is None:
        sources = list(names)
    scene = Scene(
        image_names=[f"{i:05d}.{image_ext}" for i in range(len(names))],
        cam_from_worlds=np.asarray(top.cam_from_worlds, dtype=np.float64),
        intrinsics=np.asarray(top.intrinsics, dtype=np.float64),
        images=[np.asarray(im, dtype=np.uint8) for im in images[1]],
        depths=depths,
        masks=masks,
        sources=list(sources),
    )
    scene.validate()
    log.debug("export scene from %s: %d frames, depth=%s masks=%s", geometry_stage, len(names), depths is not None,
              masks_from)  # fmt: skip
    return Assembled(scene, geometry_stage, names, masks_from)
