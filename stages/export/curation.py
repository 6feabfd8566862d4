"""vggt-omega curation records: one per exported scene, collected into ``<export_root>/metrics.jsonl``.

A record is upstream's ``metrics.jsonl`` line (schema version 1)::

    {"schema_version": 1, "sequence": <scene>, "status": "ok", "feature_config": {"mask_path",
     "max_points", "seed"}, "features": {38 *_value floats}}

or, when the features cannot be computed, ``"status": "error"`` with ``"error": "<Class>: <message>"``
instead of ``features``. The features are computed from the scene's files read as upstream reads them
(depth zeroed where the mask is 0, intrinsics with pixel centres at +0.5), stored as
``<scene>/curation.json`` and gathered under the export lock, like the sequence list.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from classifiers.curation_features import CURATION_SCHEMA_VERSION, CurationInputError, curation_features
from stages.common.exr import read_depth_exr

__all__ = ["METRICS_FILE", "RECORD_FILE", "FeatureConfig", "rebuild_metrics", "scene_record"]

METRICS_FILE = "metrics.jsonl"
RECORD_FILE = "curation.json"


@dataclass(frozen=True)
class FeatureConfig:
    """Upstream's ``feature_config``: depth-sampling seed, sample cap and the mask directory applied."""

    seed: int = 42
    max_points: int = 100_000
    mask_path: str | None = "masks"

    def as_json(self) -> dict:
        return {"mask_path": self.mask_path, "max_points": self.max_points, "seed": self.seed}


def _load(scene_dir: Path, mask_path: str | None) -> tuple[list, list, np.ndarray, np.ndarray]:
    names = json.loads((scene_dir / "image_names.json").read_text())
    images, depths = [], []
    for name in names:
        bgr = cv2.imread(str(scene_dir / "images" / name), cv2.IMREAD_COLOR)
        depth_file = scene_dir / "depths" / f"{Path(name).stem}.exr"
        if bgr is None or not depth_file.is_file():
            raise CurationInputError(f"frame {name} has no readable image or depth")
        depth = read_depth_exr(depth_file)
        if mask_path is not None:
            mask = cv2.imread(str(scene_dir / mask_path / f"{Path(name).stem}.png"), cv2.IMREAD_GRAYSCALE)
            if mask is None:
                raise CurationInputError(f"frame {name} has no mask in {mask_path}/")
            depth = np.where(mask == 0, 0.0, depth).astype(np.float32)
        images.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        depths.append(depth)
    cams = np.load(scene_dir / "cam_from_worlds.npy").astype(np.float64)
    ks = np.load(scene_dir / "intrinsics.npy").astype(np.float64)
    return images, depths, cams, ks


def scene_record(scene_dir: Path, sequence: str, config: FeatureConfig) -> dict:
    """The record of the scene written at ``scene_dir`` (also stored as ``<scene_dir>/curation.json``)."""
    record: dict = {
        "schema_version": CURATION_SCHEMA_VERSION,
        "sequence": sequence,
        "feature_config": config.as_json(),
    }
    try:
        feats = curation_features(*_load(scene_dir, config.mask_path), seed=config.seed, max_points=config.max_points)
        record.update(status="ok", features=feats)
    except CurationInputError as exc:
        record.update(status="error", error=f"{type(exc).__name__}: {exc}")
    (scene_dir / RECORD_FILE).write_text(json.dumps(record, allow_nan=False, sort_keys=True))
    return record


def rebuild_metrics(root: Path, scene_root: Path, names: Sequence[str], config: FeatureConfig) -> Path:
    """Rewrite ``<root>/metrics.jsonl`` atomically with one record per scene of ``names`` (under
    ``scene_root``). A scene without a record, or with one of another feature config, gets an error
    record (upstream refuses a file whose records disagree on the config). Call under the export lock."""
    want = config.as_json()
    lines = []
    for name in names:
        try:
            record = json.loads((scene_root / name / RECORD_FILE).read_text())
        except (FileNotFoundError, json.JSONDecodeError):
            record = None
        if record is None or record.get("feature_config") != want:
            why = "no curation record" if record is None else f"record computed with {record.get('feature_config')}"
            record = {"schema_version": CURATION_SCHEMA_VERSION, "status": "error", "feature_config": want,
                      "error": f"CurationInputError: {why}; export the clip again"}  # fmt: skip
        record["sequence"] = name
        lines.append(json.dumps(record, allow_nan=False, sort_keys=True) + "\n")
    path = root / METRICS_FILE
    tmp = root / f".{METRICS_FILE}.tmp"
    with open(tmp, "w") as fh:
        fh.writelines(lines)
        fh.flush()
        os.fsync(fh.fileno())
    os.replace(tmp, path)
    return path
