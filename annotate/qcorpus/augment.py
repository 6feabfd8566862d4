"""Perturbed copies of the corpus's ground truth, as augmentation rows (``augmented`` true): each clip's GT
scene corrupted by :func:`classifiers.corpus.build_corpus`, labelled good when the corruption is mild and
the clip is one the pipeline should accept at all (a synthetic preset expected to pass the pre-filter, or a
real case). They carry no upstream statistics (the ``sfm_*`` features are NaN) and share their clip's group,
so cross-validation never splits a clip from its copies.
"""

from __future__ import annotations

import json
from pathlib import Path

from annotate.qcorpus.table import CORPUS_FILE, read_corpus, write_corpus
from classifiers.corpus import BaseClip, build_corpus
from stages.common.layout import read_scene

__all__ = ["add_perturbed"]


def add_perturbed(out: str | Path, per_clip: int, seed: int = 0) -> int:
    """Replace the augmentation rows of ``OUT/corpus.parquet`` by ``per_clip`` perturbed copies of every
    clip's GT; returns how many it holds."""
    out = Path(out)
    rows = [r for r in read_corpus(out / CORPUS_FILE) if not r["augmented"]]
    extra = []
    for k, r in enumerate(r for r in rows if r["variant"] == "default"):
        gt_dir = out / "gt" / r["name"]
        if not (gt_dir / "cam_from_worlds.npy").is_file():
            continue
        gt = read_scene(gt_dir, load_images=False)
        try:
            meta = json.loads((gt_dir / "meta.json").read_text())
        except (OSError, ValueError):
            meta = {}
        good = meta.get("expected_verdict", "ACCEPT") == "ACCEPT"
        base = BaseClip(r["name"], gt.cam_from_worlds, gt.intrinsics, gt.depths, gt.masks, good, r["kind"])
        c = build_corpus([base], per_clip, seed=seed + k)
        for i in range(per_clip):
            extra.append(
                {
                    **{
                        f: r[f]
                        for f in ("source", "group", "kind", "seed", "n_frames", "width", "height", "crf", "variant")
                    },
                    "name": c.names[i],
                    "augmented": True,
                    "has_features": True,
                    "label": int(c.y[i]),
                    **c.features[i],
                }
            )
    write_corpus(out / CORPUS_FILE, rows + extra)
    return len(extra)
