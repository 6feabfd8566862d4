"""``vggt_omega_dataset.yaml``: a dataset entry for vggt-omega's training config, beside the export.

It goes under ``data.train.dataset.dataset_configs`` of upstream's ``training/config/default.yaml``:
the ``UnifiedDataset`` reads ``<export_root>/scenes`` through the sequence list, zeroes depth where the
valid mask is 0 (``mask_path``) and samples frames by ``ranking.npy`` (``sample_by_index: false``).
"""

from __future__ import annotations

import json
import os
from pathlib import Path

__all__ = ["DATASET_YAML", "dataset_entry", "write_dataset_entry"]

DATASET_YAML = "vggt_omega_dataset.yaml"


def dataset_entry(scene_root: Path, sequence_list: Path, name: str = "annotate", mask_path: str = "masks") -> str:
    """The YAML text of one dataset entry named ``name`` (absolute paths; strings JSON-quoted, valid YAML)."""
    q = json.dumps
    return (
        "# Paste under data.train.dataset.dataset_configs in vggt-omega's training/config/default.yaml.\n"
        "# Depth EXRs need an OpenCV build with the EXR codec (OPENCV_IO_ENABLE_OPENEXR=1).\n"
        f"{name}:\n"
        "  _target_: data.datasets.unified.UnifiedDataset\n"
        f"  UNIFIED_DIR: {q(str(scene_root))}\n"
        f"  sequence_list_file: {q(str(sequence_list))}\n"
        f"  dataset_prefix: {q('_' + name)}\n"
        f"  mask_path: {q(mask_path)}\n"
        "  sample_by_index: false\n"
        "  is_synthetic: false\n"
    )


def write_dataset_entry(root: Path, scene_root: Path, sequence_list: Path) -> Path:
    """Write ``<root>/vggt_omega_dataset.yaml`` atomically. Call under the export lock."""
    path = root / DATASET_YAML
    tmp = root / f".{DATASET_YAML}.tmp"
    tmp.write_text(dataset_entry(scene_root.resolve(), sequence_list.resolve()))
    os.replace(tmp, path)
    return path
