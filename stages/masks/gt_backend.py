"""The ``gt`` mask backend: ground-truth dynamic masks of the synthetic suite (or any unified-layout scene).

Layout: ``<gt_root>/<clip name>/dynamic_masks/NNNNN.png`` with ``sources.json`` (per GT frame the
source frame index or file name; without it GT frame k is source k). The clip name is the video's
file stem or the image folder's name (or, for a folder named ``images``/``image``/``frames``, its parent).
Each ingest frame gets the GT mask of its source frame, resized (nearest) to the ingest size.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stages.base import StageError


class MissingGroundTruth(StageError):
    """No GT masks for this clip, or none for one of its frames."""

    code = "missing_ground_truth"


def clip_name(source: str) -> str:
    p = Path(source)
    if p.is_dir():
        return p.parent.name if p.name in ("images", "image", "frames") else p.name
    return p.stem


def gt_masks(gt_root: str, source: str, entries: list[dict[str, Any]]) -> list[np.ndarray]:
    """(h, w) bool per ingest entry, from ``gt_root``."""
    root = Path(gt_root) / clip_name(source)
    mdir = root / "dynamic_masks"
    if not mdir.is_dir():
        raise MissingGroundTruth(f"no dynamic_masks/ under {root} (gt_root={gt_root!r})")
    files = sorted(mdir.glob("*.png"))
    srcs = json.loads((root / "sources.json").read_text()) if (root / "sources.json").exists() else None
    by_source = {(srcs[k] if srcs is not None else k): f for k, f in enumerate(files)}
    by_name = {f.name: f for f in files}
    out = []
    for e in entries:
        f = by_source.get(e["source"]) or by_name.get(str(e["source"]))
        if f is None:
            raise MissingGroundTruth(f"no GT mask for source frame {e['source']!r} under {mdir}")
        m = cv2.imread(str(f), cv2.IMREAD_GRAYSCALE)
        if m is None:
            raise MissingGroundTruth(f"cannot read {f}")
        if m.shape != (e["height"], e["width"]):
            m = cv2.resize(m, (e["width"], e["height"]), interpolation=cv2.INTER_NEAREST)
        out.append(m > 127)
    return out
