"""Parsers for calibration files that come with datasets (shared by ingest and the GT readers).

KITTI odometry ``calib.txt``: one rectified 3 x 4 projection matrix per line, row-major, optionally labelled
(``P0: ...``); other labelled lines (``Tr:``, velodyne-to-camera) are skipped. K = P[:, :3]. The image
folder names the camera: ``image_0`` / ``image_l`` -> P0, ``image_1`` / ``image_r`` -> P1, ``image_2`` ->
P2, ``image_3`` -> P3.
"""

from __future__ import annotations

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
