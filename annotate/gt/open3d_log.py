"""Open3D / Redwood RGB-D sequences: ``.log`` trajectory + colour images + 16-bit depth PNGs (e.g. ICL-NUIM).

A ``.log`` block is a header ``i j k`` (i = frame index) and a 4x4 camera-to-world matrix. Depth PNGs hold
z-depth in units of 1/depth_scale metres (1000: millimetres), 0 = invalid. The trajectory of such sequences is
often a reconstruction system's output, so poses are marked as a reference, depth as GT.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import cv2
import numpy as np

from annotate.gt.base import (
    GTError,
    ReaderOptions,
    find_image,
    first_dir,
    frame_sizes,
    limit,
    list_images,
    load_images,
    make_extra,
    natural_key,
    output_names,
    rigid_from_c2w,
)
from stages.common.layout import Scene

logger = logging.getLogger(__name__)

NAME = "open3d-log"
DESCRIPTION = "Open3D/Redwood RGB-D: *.log (camera-to-world) + image/ + depth/ (16-bit PNG, mm)"

PRIMESENSE = (525.0, 525.0, 319.5, 239.5)
_COLOR_DIRS = ("image", "color", "rgb")


def _logs(src: Path) -> list[Path]:
    return sorted({*src.glob("*.log"), *src.glob("*/*.log")}, key=lambda p: natural_key(str(p)))


def detect(src: Path) -> bool:
    return bool(_logs(src)) and (src / "depth").is_dir() and first_dir(src, _COLOR_DIRS) is not None


def parse_log(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``.log`` -> (frame indices (N,) int, camera-to-world (N, 4, 4))."""
    lines = [ln.split() for ln in path.read_text().splitlines() if ln.strip()]
    if not lines or len(lines) % 5:
        raise GTError(f"{path}: a .log holds blocks of 5 lines (header + 4x4 matrix), found {len(lines)} lines")
    try:
        ids = np.array([int(lines[i][0]) for i in range(0, len(lines), 5)])
        mats = np.array([lines[i + 1 : i + 5] for i in range(0, len(lines), 5)], dtype=np.float64)
    except (ValueError, IndexError) as exc:
        raise GTError(f"{path}: malformed block ({exc})") from exc
    if mats.shape[1:] != (4, 4):
        raise GTError(f"{path}: matrices must be 4x4")
    return ids, mats


def _pick_log(src: Path, options: ReaderOptions, n_images: int) -> Path:
    if options.trajectory is not None:
        p = Path(options.trajectory)
        p = p if p.is_absolute() else src / p
        if not p.is_file():
            raise GTError(f"trajectory {p} not found")
        return p
    logs = _logs(src)
    if len(logs) == 1:
        return logs[0]
    exact = [p for p in logs if len(parse_log(p)[0]) == n_images]
    if len(exact) == 1:
        return exact[0]
    raise GTError(f"{src}: several .log files {[str(p.relative_to(src)) for p in logs]}; choose one (trajectory)")


def _intrinsics(src: Path, options: ReaderOptions) -> tuple[np.ndarray, str]:
    if options.fx is not None:
        fx, fy, cx, cy = options.fx, options.fy, options.cx, options.cy
        return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64), "options"
    for name in ("camera_intrinsic.json", "intrinsic.json"):
        p = src / name
        if p.is_file():
            try:  # Open3D PinholeCameraIntrinsic JSON: intrinsic_matrix is column-major
                k = np.array(json.loads(p.read_text())["intrinsic_matrix"], dtype=np.float64).reshape(3, 3).T
            except (ValueError, KeyError) as exc:
                raise GTError(f"{p}: not an Open3D intrinsic JSON ({exc})") from exc
            return k, name
    fx, fy, cx, cy = PRIMESENSE
    return np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1]], dtype=np.float64), "PrimeSense default"


def read(src: Path, options: ReaderOptions) -> Scene:
    """Read an RGB-D folder (``image|color|rgb/``, ``depth/``, a ``.log``) with GT depth and reference poses."""
    color_dir = first_dir(src, _COLOR_DIRS)
    if color_dir is None or not (src / "depth").is_dir():
        raise GTError(f"{src}: needs a colour folder ({'/'.join(_COLOR_DIRS)}) and depth/")
    colors = list_images(color_dir)
    log = _pick_log(src, options, len(colors))
    ids, c2w = parse_log(log)
    by_stem = {int(p.stem): p for p in colors if p.stem.isdigit()}
    pairs = []
    for k, frame in enumerate(ids):
        img = by_stem.get(int(frame)) if by_stem else (colors[k] if k < len(colors) else None)
        if img is None:
            raise GTError(f"{log}: frame {frame} has no image in {color_dir}")
        dep = find_image(src / "depth", img.stem)
        if dep is None:
            raise GTError(f"{src / 'depth'}: no depth for {img.name}")
        pairs.append((img, dep, k))
    pairs = pairs[: limit(len(pairs), options)]
    k_mat, k_from = _intrinsics(src, options)
    depths = None
    if options.load_images:
        raw = [cv2.imread(str(d), cv2.IMREAD_UNCHANGED) for _, d, _ in pairs]
        for (_, d, _), r in zip(pairs, raw, strict=True):
            if r is None or r.ndim != 2:
                raise GTError(f"{d}: not a one-channel depth PNG")
        depths = (np.stack(raw).astype(np.float32) / np.float32(options.depth_scale)).astype(np.float32)
    images = load_images([p for p, _, _ in pairs], options)
    if images is not None and depths is not None and images[0].shape[:2] != depths.shape[1:]:
        raise GTError(f"{src}: images are {images[0].shape[:2]}, depth maps {depths.shape[1:]}")
    n = len(pairs)
    return Scene(
        image_names=output_names([p.stem for p, _, _ in pairs]),
        cam_from_worlds=rigid_from_c2w(c2w[[k for _, _, k in pairs]]),
        intrinsics=np.repeat(k_mat[None], n, axis=0),
        images=images,
        depths=depths,
        sources=[p.name for p, _, _ in pairs],
        image_sizes=frame_sizes([p for p, _, _ in pairs], images),
        extra=make_extra(
            NAME,
            src,
            intrinsics="gt" if k_from != "PrimeSense default" else "assumed",
            poses="reference",
            depth="gt",
            pose_scale="metric",
            notes=[f"intrinsics from {k_from}", f"poses from {log.name} (camera-to-world, inverted)"],
            trajectory=str(log.relative_to(src)) if log.is_relative_to(src) else str(log),
            depth_scale=options.depth_scale,
        ),
    )
