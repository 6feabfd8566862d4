"""Read and write the matches stage's artifacts.

``keypoints.npz``  one (K, 2) float32 array per frame, keyed by the frame stem ("00000"), COLMAP pixel
                   convention (top-left pixel centre at (0.5, 0.5)).
``matches.npz``    one (M, 2) uint32 array of verified matches per pair, keyed "i_j" (frame indices, i < j).
``two_view.json``  {"frames": [names], "sources": [...], "width", "height" (the first frame's size; a photo
                   collection's frames may differ, see ingest's frames.json), "ordered": bool,
                   "pairs": [{"i", "j", "putative", "inliers", "h_ratio", "F"}]} for every matched pair,
                   verified or not.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from stages.base import StageError
from stages.matches.features import Pair


class MatchesArtifactError(StageError):
    """The matches artifacts are missing or inconsistent."""


@dataclass
class MatchesData:
    """A clip's correspondences as the sfm stage reads them (``width``, ``height``: the first frame's)."""

    frames: list[str]
    sources: list[str | int]
    width: int
    height: int
    keypoints: list[np.ndarray]
    matches: dict[Pair, np.ndarray]
    two_view: list[dict[str, Any]]
    ordered: bool


def write_matches(
    d: Path,
    frames: list[str],
    sources: list[str | int],
    size: tuple[int, int],
    keypoints: list[np.ndarray],
    matches: dict[Pair, np.ndarray],
    two_view: list[dict[str, Any]],
    ordered: bool,
) -> None:
    np.savez_compressed(
        d / "keypoints.npz", **{Path(n).stem: k.astype(np.float32) for n, k in zip(frames, keypoints, strict=True)}
    )
    np.savez_compressed(d / "matches.npz", **{f"{i}_{j}": m.astype(np.uint32) for (i, j), m in matches.items()})
    meta = {
        "frames": frames,
        "sources": sources,
        "width": size[0],
        "height": size[1],
        "ordered": ordered,
        "pairs": two_view,
    }
    (d / "two_view.json").write_text(json.dumps(meta))


def read_matches(d: Path) -> MatchesData:
    try:
        meta = json.loads((d / "two_view.json").read_text())
        with np.load(d / "keypoints.npz") as kz:
            keypoints = [kz[Path(n).stem] for n in meta["frames"]]
        with np.load(d / "matches.npz") as mz:
            matches = {tuple(int(x) for x in k.split("_")): mz[k].astype(np.int64) for k in mz.files}
    except (FileNotFoundError, KeyError) as exc:
        raise MatchesArtifactError(f"{d}: matches artifacts incomplete: {exc}") from exc
    return MatchesData(
        meta["frames"],
        meta["sources"],
        meta["width"],
        meta["height"],
        keypoints,
        matches,
        meta["pairs"],
        meta["ordered"],
    )  # type: ignore[arg-type]
