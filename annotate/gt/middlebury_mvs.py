"""Middlebury multi-view stereo (Seitz et al. 2006) ``*_par.txt`` calibration.

One line per image: ``name k11 .. k33 r11 .. r33 t1 t2 t3`` with projection P = K [R | t], i.e. R, t are
camera-from-world (world-to-camera), OpenCV axes, image origin top-left. The first line may hold the count.
"""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np

from annotate.gt.base import (
    GTError,
    ReaderOptions,
    first_dir,
    frame_sizes,
    limit,
    load_images,
    make_extra,
    output_names,
)
from stages.common.layout import Scene

logger = logging.getLogger(__name__)

NAME = "middlebury-mvs"
DESCRIPTION = "Middlebury MVS: *_par.txt ('name K R t', world-to-camera) + images"


def _par_files(src: Path) -> list[Path]:
    return sorted({*src.glob("*_par.txt"), *src.glob("gt/*_par.txt")})


def detect(src: Path) -> bool:
    return bool(_par_files(src))


def parse_par(path: Path) -> list[tuple[str, np.ndarray, np.ndarray]]:
    """``_par.txt`` -> [(image name, K (3, 3) px, cam_from_world (3, 4))] in file order."""
    out = []
    for lineno, line in enumerate(path.read_text().splitlines(), 1):
        tok = line.split()
        if not tok or (len(tok) == 1 and tok[0].isdigit()):
            continue
        if len(tok) != 22:
            raise GTError(f"{path}:{lineno}: expected 'name' + 21 numbers, found {len(tok)} fields")
        try:
            v = np.array(tok[1:], dtype=np.float64)
        except ValueError as exc:
            raise GTError(f"{path}:{lineno}: {exc}") from exc
        cam = np.concatenate([v[9:18].reshape(3, 3), v[18:21, None]], axis=1)
        out.append((tok[0], v[0:9].reshape(3, 3), cam))
    if not out:
        raise GTError(f"{path}: no camera lines")
    return out


def read(src: Path, options: ReaderOptions) -> Scene:
    """Read a folder with ``*_par.txt`` (in it or in ``gt/``) and the images it names."""
    pars = _par_files(src)
    if not pars:
        raise GTError(f"{src}: no *_par.txt file")
    if len(pars) > 1:
        raise GTError(f"{src}: several *_par.txt files: {[p.name for p in pars]}")
    entries = parse_par(pars[0])
    entries = entries[: limit(len(entries), options)]
    folders = [d for d in (first_dir(src, ("images",)), src, pars[0].parent) if d is not None]
    paths = []
    for name, _, _ in entries:
        p = next((d / name for d in folders if (d / name).is_file()), None)
        if p is None:
            raise GTError(f"{pars[0]}: image {name} not found in {[str(d) for d in folders]}")
        paths.append(p)
    images = load_images(paths, options)
    return Scene(
        image_names=output_names([p.stem for p in paths]),
        cam_from_worlds=np.array([e[2] for e in entries]),
        intrinsics=np.array([e[1] for e in entries]),
        images=images,
        sources=[p.name for p in paths],
        image_sizes=frame_sizes(paths, images),
        extra=make_extra(
            NAME, src, intrinsics="gt", poses="gt", depth="none", pose_scale="metric", par_file=pars[0].name
        ),
    )
