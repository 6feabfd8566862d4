"""Middlebury 2014 rectified stereo pair: left disparity + calibration -> left metric depth, two cameras.

Disparity convention (checked on pixels of the Motorcycle pair): x_right = x_left - d for the left map.
Depth Z = baseline * fx / (d + doffs), doffs = cx_right - cx_left. Non-finite disparity (NaN or inf) is
invalid. Frame 0 is the left camera at the world origin; frame 1 is the right camera, translated by
+baseline along the left x axis with the same rotation, so its camera-from-world is [I | (-baseline, 0, 0)]
and its principal point is cx_left + doffs. The right view has no GT depth (zeros = invalid).

Calibration: ``calib.json`` (fx, fy, cx, cy, doffs_px, baseline_m; optional cx_right) or the native
``calib.txt`` (cam0=[..], cam1=[..], doffs, baseline in millimetres). Disparity: ``*disp*.npz`` (first
array) or ``disp0*.pfm``. Images: ``*left*``/``*right*`` or ``im0``/``im1``.
"""

from __future__ import annotations

import json
import logging
from pathlib import Path

import numpy as np

from annotate.gt.base import (
    GTError,
    ReaderOptions,
    first_dir,
    frame_sizes,
    list_images,
    load_images,
    make_extra,
    output_names,
)
from stages.common.calib_files import middlebury_calib_from_json, parse_middlebury_calib
from stages.common.layout import Scene

logger = logging.getLogger(__name__)

NAME = "middlebury-stereo"
DESCRIPTION = "Middlebury 2014 stereo: left disparity (+ calib) -> left metric depth, rectified pair"


def _disp_file(src: Path) -> Path | None:
    for folder in (src, src / "gt"):
        cands = sorted(folder.glob("*disp*.npz")) + sorted(folder.glob("disp0*.pfm"))
        if cands:
            return cands[0]
    return None


def _calib_file(src: Path) -> Path | None:
    return next((p for d in (src, src / "gt") for p in (d / "calib.json", d / "calib.txt") if p.is_file()), None)


def detect(src: Path) -> bool:
    return _disp_file(src) is not None and _calib_file(src) is not None


def read_pfm(path: Path) -> np.ndarray:
    """A one-channel PFM as (H, W) float32, top row first (PFM stores rows bottom-up)."""
    with open(path, "rb") as f:
        if f.readline().strip() != b"Pf":
            raise GTError(f"{path}: not a one-channel PFM (header 'Pf')")
        w, h = (int(x) for x in f.readline().split())
        scale = float(f.readline())
        data = np.frombuffer(f.read(), dtype="<f4" if scale < 0 else ">f4")
    if data.size != w * h:
        raise GTError(f"{path}: expected {w * h} floats, found {data.size}")
    return np.flipud(data.reshape(h, w)).astype(np.float32)


def _load_disparity(path: Path) -> np.ndarray:
    if path.suffix == ".pfm":
        return read_pfm(path)
    with np.load(path) as z:
        return np.asarray(z[z.files[0]], dtype=np.float32)


def parse_calib(path: Path) -> dict[str, float]:
    """-> {fx, fy, cx, cy, cx_right, doffs, baseline (metres)}."""
    if path.suffix == ".json":
        try:
            c = middlebury_calib_from_json(json.loads(path.read_text()))
        except (KeyError, TypeError, ValueError) as exc:
            raise GTError(f"{path}: needs fx, fy, cx, cy, doffs_px, baseline_m ({exc!r})") from exc
    else:
        try:
            c = parse_middlebury_calib(path.read_text())
        except ValueError as exc:
            raise GTError(f"{path}: needs cam0, cam1, doffs, baseline ({exc})") from exc
    if c.baseline_mm is None:
        raise GTError(f"{path}: needs cam0, cam1, doffs, baseline (no baseline= line)")
    return {
        "fx": c.cam0[0, 0],
        "fy": c.cam0[1, 1],
        "cx": c.cam0[0, 2],
        "cy": c.cam0[1, 2],
        "cx_right": c.cam1[0, 2],
        "doffs": c.doffs,
        "baseline": c.baseline_mm / 1000.0,
    }


def _pair(src: Path) -> tuple[Path, Path]:
    imgs = list_images(first_dir(src, ("images",)) or src)
    by = {p.stem.lower(): p for p in imgs}
    if "im0" in by and "im1" in by:
        return by["im0"], by["im1"]
    left = [p for p in imgs if "left" in p.stem.lower()]
    right = [p for p in imgs if "right" in p.stem.lower()]
    if len(left) != 1 or len(right) != 1:
        raise GTError(f"{src}: expected one *left* and one *right* image (or im0/im1), found {[p.name for p in imgs]}")
    return left[0], right[0]


def read(src: Path, options: ReaderOptions) -> Scene:
    """Read a stereo-pair folder into a 2-frame scene (left with GT depth, right without)."""
    disp_path, calib_path = _disp_file(src), _calib_file(src)
    if disp_path is None or calib_path is None:
        raise GTError(f"{src}: needs a disparity file (*disp*.npz or disp0.pfm) and calib.json / calib.txt")
    c = parse_calib(calib_path)
    paths = list(_pair(src))
    k_left = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]], dtype=np.float64)
    k_right = k_left.copy()
    k_right[0, 2] = c["cx_right"]
    cams = np.zeros((2, 3, 4))
    cams[:, :, :3] = np.eye(3)
    cams[1, 0, 3] = -c["baseline"]
    n = 1 if options.max_frames == 1 else 2
    images = load_images(paths[:n], options)
    depths = None
    if options.load_images:
        disp = _load_disparity(disp_path)
        if images is not None and disp.shape != images[0].shape[:2]:
            raise GTError(f"{disp_path}: disparity is {disp.shape}, left image is {images[0].shape[:2]}")
        denom = disp.astype(np.float64) + c["doffs"]
        with np.errstate(invalid="ignore", divide="ignore"):
            depth = np.where(np.isfinite(denom) & (denom > 0), c["baseline"] * c["fx"] / denom, 0.0)
        depths = np.stack([depth, np.zeros_like(depth)][:n]).astype(np.float32)
        logger.info("%s: %d of %d left pixels have GT depth", src.name, int((depth > 0).sum()), depth.size)
    return Scene(
        image_names=output_names([p.stem for p in paths[:n]]),
        cam_from_worlds=cams[:n],
        intrinsics=np.stack([k_left, k_right])[:n],
        images=images,
        depths=depths,
        sources=[p.name for p in paths[:n]],
        image_sizes=frame_sizes(paths[:n], images),
        extra=make_extra(
            NAME,
            src,
            intrinsics="gt",
            poses="gt",
            depth="partial",
            pose_scale="metric",
            notes=[
                "frame 0 = left (depth from disparity), frame 1 = right (no GT depth: zeros)",
                "x_right = x_left - disparity; Z = baseline * fx / (disparity + doffs); cx_right = cx + doffs",
            ],
            baseline_m=c["baseline"],
            doffs_px=c["doffs"],
        ),
    )
