"""The ground-truth format registry, format detection, and conversion to the unified layout."""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from annotate.gt import colmap, kitti, middlebury_mvs, middlebury_stereo, nerf, open3d_log, strecha, unified
from annotate.gt.base import GTError, ReaderOptions
from stages.common.layout import Scene, is_scene_dir, write_scene

logger = logging.getLogger(__name__)


@dataclass(frozen=True)
class GTFormat:
    """One readable format: ``read(src, options) -> Scene``; ``detect(src) -> bool`` looks at file names only."""

    name: str
    description: str
    read: Callable[[Path, ReaderOptions], Scene]
    detect: Callable[[Path], bool]


def _fmt(module: object) -> GTFormat:
    return GTFormat(module.NAME, module.DESCRIPTION, module.read, module.detect)  # type: ignore[attr-defined]


#: Formats by name, in the order ``auto`` tries them: the most specific file signatures first
#: (middlebury-mvs before strecha, since both may carry a gt/cameras.json).
READERS: dict[str, GTFormat] = {
    f.name: f for f in map(_fmt, (unified, colmap, nerf, middlebury_stereo, middlebury_mvs, strecha, kitti, open3d_log))
}
FORMAT_NAMES: tuple[str, ...] = (
    "strecha",
    "middlebury-mvs",
    "middlebury-stereo",
    "kitti",
    "open3d-log",
    "nerf-transforms",
    "colmap",
    "unified",
)


@dataclass(frozen=True)
class ConvertResult:
    """What :func:`convert` wrote: the scene directory, the format read, frame count, and whether depth is GT."""

    out: Path
    format: str
    n_frames: int
    has_depth: bool


def detect_format(src: str | Path) -> str:
    """The name of the first format whose files are present in ``src``; GTError when none is."""
    src = Path(src)
    if not src.is_dir():
        raise GTError(f"{src} is not a directory")
    for f in READERS.values():
        if f.detect(src):
            return f.name
    raise GTError(f"{src}: no known ground-truth format found (known: {', '.join(FORMAT_NAMES)})")


def read_gt(src: str | Path, fmt: str = "auto", options: ReaderOptions | None = None) -> Scene:
    """Read ``src`` in format ``fmt`` (a :data:`READERS` name, or "auto") into a unified-layout Scene."""
    src = Path(src)
    options = options or ReaderOptions()
    if not src.is_dir():
        raise GTError(f"{src} is not a directory")
    if fmt == "auto":
        fmt = detect_format(src)
        logger.info("%s: detected format %s", src, fmt)
    if fmt not in READERS:
        raise GTError(f"unknown format {fmt!r} (known: {', '.join(FORMAT_NAMES)}, auto)")
    scene = READERS[fmt].read(src, options)
    scene.validate()
    logger.info("%s: read %d frames as %s", src, len(scene), fmt)
    return scene


def convert(src: str | Path, out: str | Path, fmt: str = "auto", options: ReaderOptions | None = None) -> ConvertResult:
    """Convert ``src`` to a unified-layout scene at ``out``, written atomically.

    An existing ``out`` is replaced only if it is a scene directory or empty, never another folder.
    """
    out = Path(out)
    if out.exists() and not (is_scene_dir(out) or (out.is_dir() and not any(out.iterdir()))):
        raise GTError(f"{out} exists and is not a scene directory; refusing to replace it")
    options = options or ReaderOptions()
    if not options.load_images:
        raise GTError("convert needs load_images=True (it copies the images)")
    scene = read_gt(src, fmt, options)
    if out.exists() and not any(out.iterdir()):
        out.rmdir()
    write_scene(out, scene)
    name = str(scene.extra.get("gt_format", fmt))
    logger.info("wrote %s (%d frames, %s)", out, len(scene), name)
    return ConvertResult(out=out, format=name, n_frames=len(scene), has_depth=scene.depths is not None)
