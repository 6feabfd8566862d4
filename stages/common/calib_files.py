"""Parsers for calibration files that come with datasets (shared by ingest and the GT readers).

KITTI odometry ``calib.txt``: one rectified 3 x 4 projection matrix per line, row-major, optionally labelled
(``P0: ...``); other labelled lines (``Tr:``, velodyne-to-camera) are skipped. K = P[:, :3]. The image
folder names the camera: ``image_0`` / ``image_l`` -> P0, ``image_1`` / ``image_r`` -> P1, ``image_2`` ->
P2, ``image_3`` -> P3.

Middlebury stereo ``calib.txt`` (2005-2021 datasets), beside ``im0.png`` (left) and ``im1.png`` (right):
``key=value`` lines, ``cam0=[f 0 cx; 0 f cy; 0 0 1]`` and ``cam1=[...]`` (pixels; the two differ in cx by
``doffs``), ``baseline`` in millimetres, ``width`` / ``height`` of the images, and others (``ndisp``,
``vmin`` ...) that are not used here.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

#: KITTI image folder name -> index of its projection matrix in calib.txt
KITTI_IMAGE_DIRS = {"image_0": 0, "image_l": 0, "image_1": 1, "image_r": 1, "image_2": 2, "image_3": 3}


def parse_kitti_projections(text: str) -> list[np.ndarray]:
    """``calib.txt`` contents -> [P0, P1, ...], each (3, 4) float64. Raises ValueError on a malformed
    projection line or when there is none."""
    mats = []
    for line in text.splitlines():
        tok = line.split()
        if tok and tok[0].endswith(":"):
            if not tok[0].startswith("P"):
                continue
            tok = tok[1:]
        if not tok:
            continue
        if len(tok) != 12:
            raise ValueError(f"a projection line needs 12 numbers, found {len(tok)}")
        mats.append(np.array(tok, dtype=np.float64).reshape(3, 4))
    if not mats:
        raise ValueError("no projection matrices")
    return mats


@dataclass(frozen=True)
class MiddleburyCalib:
    """``cam0`` / ``cam1``: (3, 3) K of the left / right image, Middlebury's pixel coordinates; ``doffs``:
    cx1 - cx0 in pixels; ``baseline_mm``; ``size``: (width, height) when the file gives it."""

    cam0: np.ndarray
    cam1: np.ndarray
    doffs: float
    baseline_mm: float | None
    size: tuple[int, int] | None


def is_middlebury_calib(text: str) -> bool:
    """Whether a ``calib.txt`` is Middlebury's (it has a ``cam0=`` line)."""
    return any(line.replace(" ", "").startswith("cam0=") for line in text.splitlines())


def parse_middlebury_calib(text: str) -> MiddleburyCalib:
    """Middlebury ``calib.txt`` contents -> :class:`MiddleburyCalib`. Raises ValueError when cam0 / cam1 are
    missing or not 3 x 3 with positive focal lengths, or a number does not parse."""
    kv = {k.strip(): v.strip() for k, v in (line.split("=", 1) for line in text.splitlines() if "=" in line)}
    cams = []
    for key in ("cam0", "cam1"):
        if key not in kv:
            raise ValueError(f"no {key}= line")
        values = [v for v in re.split(r"[\s;]+", kv[key].strip("[] ")) if v]
        if len(values) != 9:
            raise ValueError(f"{key} needs 9 numbers, found {len(values)}")
        k = np.array(values, dtype=np.float64).reshape(3, 3)
        if not (k[0, 0] > 0 and k[1, 1] > 0):
            raise ValueError(f"{key}: focal lengths must be positive")
        cams.append(k)
    doffs = float(kv["doffs"]) if "doffs" in kv else float(cams[1][0, 2] - cams[0][0, 2])
    baseline = float(kv["baseline"]) if "baseline" in kv else None
    size = (int(kv["width"]), int(kv["height"])) if "width" in kv and "height" in kv else None
    return MiddleburyCalib(cams[0], cams[1], doffs, baseline, size)


def format_middlebury_calib(c: MiddleburyCalib) -> str:
    """The ``calib.txt`` text of ``c`` (what :func:`parse_middlebury_calib` reads back)."""

    def mat(k: np.ndarray) -> str:
        return "[" + "; ".join(" ".join(f"{v:.10g}" for v in row) for row in k) + "]"

    lines = [f"cam0={mat(c.cam0)}", f"cam1={mat(c.cam1)}", f"doffs={c.doffs:.10g}"]
    if c.baseline_mm is not None:
        lines.append(f"baseline={c.baseline_mm:.10g}")
    if c.size is not None:
        lines += [f"width={c.size[0]}", f"height={c.size[1]}"]
    return "\n".join(lines) + "\n"


def middlebury_calib_from_json(d: dict) -> MiddleburyCalib:
    """A rectified pair's calibration from a JSON object (the shared Middlebury case's ``gt/calib.json``):
    fx, fy, cx, cy, ``doffs_px`` (or ``doffs``; cx1 - cx0), ``baseline_m`` (or ``baseline``, metres), and
    optionally ``cx_right`` (default cx + doffs), width, height. Raises KeyError / TypeError / ValueError
    when a value is missing or not a number."""
    k0 = np.array([[float(d["fx"]), 0.0, float(d["cx"])], [0.0, float(d["fy"]), float(d["cy"])], [0.0, 0.0, 1.0]])
    doffs = float(d["doffs_px"] if "doffs_px" in d else d["doffs"])
    baseline_m = float(d["baseline_m"] if "baseline_m" in d else d["baseline"])
    k1 = k0.copy()
    k1[0, 2] = float(d.get("cx_right", k0[0, 2] + doffs))
    size = (int(d["width"]), int(d["height"])) if "width" in d and "height" in d else None
    return MiddleburyCalib(k0, k1, doffs, baseline_m * 1000.0, size)
