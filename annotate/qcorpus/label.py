"""One corpus row per clip of a corpus workdir: where the pipeline stopped, the quality features of its
reconstruction, its accuracy against ground truth and the label that accuracy gives.

A clip that reaches the quality stage takes that stage's feature row. A clip a geometry stage (sfm, mvs,
consistency) rejected after reconstructing it gets its features computed the quality stage's way from that
stage's artifacts, and label 0: an extra negative (its GT label is kept beside). A clip with no
reconstruction has no features; its row says where it stopped.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from annotate.evaluation.evaluate import ClipMetrics, evaluate_scene
from annotate.evaluation.workdir import ClipOutcome, clip_outcomes, match_clips_to_gt
from classifiers.features import FEATURE_SCHEMA
from manifests.inspect import current_rows, stages_in
from stages.common.layout import read_scene
from stages.quality.inputs import QualityInputError, find_scene
from stages.quality.stage import scene_features

log = logging.getLogger(__name__)

__all__ = ["GEOMETRY_STAGES", "LabelRule", "clip_rows"]

#: Stages whose artifacts hold a reconstruction the quality features can be computed from, deepest first.
GEOMETRY_STAGES = ("consistency", "mvs", "sfm")


@dataclass(frozen=True)
class LabelRule:
    """A reconstruction is good when its cameras and depths reach these (percent, against GT)."""

    auc30_min: float = 95.0  #: camera AUC@30, percent
    auc3_min: float = 60.0  #: camera AUC@3, percent
    delta_min: float = 99.0  #: depth delta<1.25 on valid pixels, percent (where the GT has depth)

    def good(self, m: ClipMetrics) -> bool | None:
        """The label of a clip's metrics; None when its cameras could not be scored."""
        if m.auc30 is None or m.auc3 is None:
            return None
        depth_ok = m.delta125 is None or m.delta125 >= self.delta_min
        return bool(m.auc30 >= self.auc30_min and m.auc3 >= self.auc3_min and depth_ok)


def _upstream(workdir: Path, rows: Mapping[str, Mapping[str, dict]], clip_id: str) -> tuple[dict, dict]:
    dirs, ups = {}, {}
    for stage, by_clip in rows.items():
        row = by_clip.get(clip_id)
        if row is None:
            continue
        ups[stage] = row
        if stage in GEOMETRY_STAGES and row["status"] != "failed" and row.get("artifact_dir"):
            dirs[stage] = workdir / row["artifact_dir"]
    return dirs, ups


def _features(
    workdir: Path, rows: Mapping[str, Mapping[str, dict]], o: ClipOutcome
) -> tuple[dict[str, float] | None, bool | None]:
    """(features, the quality stage's rule verdict) of one clip; (None, None) without a reconstruction."""
    q = rows.get("quality", {}).get(o.clip_id)
    if q is not None and q["status"] != "failed":
        return {n: _num(q.get(n)) for n in FEATURE_SCHEMA.names}, not q.get("failed_rules")
    dirs, ups = _upstream(workdir, rows, o.clip_id)
    try:
        find_scene(dirs)
        _, _, feats = scene_features(dirs, ups)
    except (QualityInputError, OSError, ValueError) as exc:
        log.debug("%s: no features (%s)", o.clip_id[:8], exc)
        return None, None
    return feats, None


def _num(v: Any) -> float:
    return math.nan if v is None else float(v)


def clip_rows(
    workdir: str | Path, gt_root: str | Path, sources: Mapping[str, str], rule: LabelRule = LabelRule()
) -> dict[str, dict[str, Any]]:
    """{input path: row} for the clips of ``workdir`` whose input is in ``sources`` ({resolved input path:
    item name}). A row holds: name, clip_id, stage (where the clip stopped, or quality), status there,
    reason_code, has_features, rules_accept (the quality stage's rule checks; None when it did not run),
    auc3, auc30, delta125, registered_fraction, gt_good (None without GT metrics), label (gt_good for a
    clip that reached quality, 0 for one a geometry stage rejected, None otherwise), seconds (its stages'
    wall time) and every feature (NaN when not computable)."""
    workdir = Path(workdir)
    present = stages_in(workdir)
    rows = {s: {r["clip_id"]: r for r in current_rows(workdir, s).to_pylist()} for s in present}
    outcomes = [o for o in clip_outcomes(workdir) if str(Path(o.source).resolve()) in sources]
    gt_of = match_clips_to_gt(outcomes, gt_root)
    out = {}
    for o in outcomes:
        src = str(Path(o.source).resolve())
        metrics = None
        if o.clip_id in gt_of:
            gt = read_scene(gt_of[o.clip_id], load_images=False)
            pred = read_scene(o.prediction, load_images=False) if o.prediction else None
            metrics = evaluate_scene(pred, gt, o.universe, clip_id=o.clip_id, accepted=o.accepted, stage=o.stage)
        else:
            log.warning("%s (%s): no GT scene matches", o.clip_id[:8], o.source)
        feats, rules_ok = _features(workdir, rows, o)
        gt_good = None if metrics is None else rule.good(metrics)
        reached_quality = o.clip_id in rows.get("quality", {}) and rows["quality"][o.clip_id]["status"] != "failed"
        label = None
        if feats is not None and gt_good is not None:
            label = int(gt_good) if reached_quality else 0
        stage_row = rows.get(o.stage, {}).get(o.clip_id, {})
        row = {
            "name": sources[src],
            "clip_id": o.clip_id,
            "stage": o.stage,
            "status": stage_row.get("status"),
            "reason_code": stage_row.get("reason_code"),
            "has_features": feats is not None,
            "rules_accept": rules_ok,
            "gt_good": gt_good,
            "label": label,
            "seconds": float(sum(float(r[o.clip_id]["seconds"] or 0.0) for r in rows.values() if o.clip_id in r)),
        }
        for k in ("auc3", "auc30", "delta125", "registered_fraction"):
            row[k] = None if metrics is None else getattr(metrics, k)
        row.update({n: math.nan if feats is None else float(feats[n]) for n in FEATURE_SCHEMA.names})
        out[src] = row
    return out


def sources_of(paths: Sequence[tuple[Path, str]]) -> dict[str, str]:
    """{resolved input path: item name} of (input path, name) pairs."""
    return {str(Path(p).resolve()): n for p, n in paths}
