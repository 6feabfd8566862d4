"""Reading ingest's artifacts: the frame list and the frames themselves (shared by prefilter and masks)."""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from stages.base import StageError


class MissingFrames(StageError):
    """ingest's frames.json or a frame it lists is missing or unreadable."""

    code = "missing_frames"


def read_entries(ingest_dir: Path) -> list[dict[str, Any]]:
    """ingest's frames.json: per frame {name, source, width, height, scale}."""
    path = ingest_dir / "frames.json"
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError) as exc:
        raise MissingFrames(f"cannot read {path}: {exc}") from None


def read_rgb(ingest_dir: Path, name: str) -> np.ndarray:
    """One ingest frame as RGB uint8 (H, W, 3)."""
    path = ingest_dir / "frames" / name
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if bgr is None:
        raise MissingFrames(f"cannot read frame {path}")
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


def read_all(ingest_dir: Path) -> tuple[list[dict[str, Any]], list[np.ndarray]]:
    """(entries, RGB frames) in ingest order."""
    entries = read_entries(ingest_dir)
    return entries, [read_rgb(ingest_dir, e["name"]) for e in entries]


def evenly(n: int, k: int) -> list[int]:
    """k indices spread evenly over range(n), first and last included (all of them when k >= n)."""
    if k >= n:
        return list(range(n))
    return sorted({round(i * (n - 1) / max(k - 1, 1)) for i in range(k)})


def to_gray(rgb: np.ndarray, max_side: int) -> np.ndarray:
    """Grey uint8 (h, w) with max(h, w) <= max_side (INTER_AREA), never enlarged."""
    g = cv2.cvtColor(rgb, cv2.COLOR_RGB2GRAY)
    s = max_side / max(g.shape)
    if s < 1:
        g = cv2.resize(g, (max(1, round(g.shape[1] * s)), max(1, round(g.shape[0] * s))), interpolation=cv2.INTER_AREA)
    return g


def common_size(frames: Sequence[np.ndarray]) -> list[np.ndarray]:
    """The frames, those whose (h, w) differs from the first frame's resized to it (an unordered photo
    collection mixes sizes and orientations; the pre-filter's measures compare frames pixel by pixel,
    and a distorted aspect ratio is harmless to them)."""
    if not frames:
        return []
    h, w = frames[0].shape[:2]
    interp = cv2.INTER_AREA
    return [f if f.shape[:2] == (h, w) else cv2.resize(f, (w, h), interpolation=interp) for f in frames]
