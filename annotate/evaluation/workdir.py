"""Evaluate a pipeline workdir: every clip's outcome (accepted, or where it stopped and why) and, for
clips with ground truth, its labels against it.

A clip's prediction is its exported scene when export ran, else the ``scene/`` artifact of the deepest
geometry stage it reached (consistency, then mvs, then sfm). The evaluation universe is the frames ingest sampled, so a frame the pipeline
ingested but did not register counts as a failure; frames ingest did not sample do not count.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from annotate.evaluation.evaluate import ClipMetrics, evaluate_scene
from annotate.evaluation.matching import discover_scenes, scene_aliases
from manifests.inspect import current_rows, stages_in
from stages.common.layout import Scene, read_scene
from stages.registry import load_builtin_stages, registered

log = logging.getLogger(__name__)

#: Stages whose artifacts hold a ``scene/`` prediction, deepest first.
PREDICTION_STAGES = ("consistency", "mvs", "sfm")


@dataclass(frozen=True)
class ClipOutcome:
    """Where a clip got to: ``stage`` is the stage that rejected / failed it, or the last it passed."""

    clip_id: str
    source: str
    accepted: bool
    stage: str
    reason: str | None
    prediction: Path | None  # a scene directory
    universe: list[str | int] | None  # ingest's sampled source keys


def stage_order(workdir: str | Path) -> list[str]:
    """The stages with manifests in ``workdir``, in DAG order (unknown ones last)."""
    load_builtin_stages()
    present = stages_in(Path(workdir))
    known = [s for s in registered() if s in present]
    return known + [s for s in present if s not in known]


def stop_point(rows: dict[str, dict[str, Any]], order: list[str], first: str) -> tuple[str, bool, str | None]:
    """Where a clip got to from its rows by stage: (the last stage with a row, or the first not-ok one;
    accepted so far; the rejection reason or failure text)."""
    stage = first
    for s in order:
        row = rows.get(s)
        if row is None:
            continue
        stage = s
        if row["status"] != "ok":
            reason = row["reason"] if row["status"] == "rejected" else f"{row['error_type']}: {row['error']}"
            return stage, False, reason
    return stage, True, None


def clip_outcomes(workdir: str | Path) -> list[ClipOutcome]:
    """One outcome per clip that has an ingest row, in source order."""
    workdir = Path(workdir)
    order = stage_order(workdir)
    if "ingest" not in order:
        return []
    rows = {s: {r["clip_id"]: r for r in current_rows(workdir, s).to_pylist()} for s in order}
    out = []
    for clip_id, ingest in sorted(rows["ingest"].items(), key=lambda kv: kv[1]["source"]):
        stage, accepted, reason = stop_point({s: rows[s].get(clip_id) for s in order}, order, "ingest")
        prediction = None
        export = rows.get("export", {}).get(clip_id)
        if export and export["status"] == "ok" and export["export_path"] and Path(export["export_path"]).is_dir():
            prediction = Path(export["export_path"])
        for s in PREDICTION_STAGES if prediction is None else ():
            row = rows.get(s, {}).get(clip_id)
            if row and row["artifact_dir"] and (workdir / row["artifact_dir"] / "scene").is_dir():
                prediction = workdir / row["artifact_dir"] / "scene"
                break
        universe = None
        frames_json = workdir / (ingest["artifact_dir"] or "") / "frames.json"
        if ingest["status"] == "ok" and ingest["artifact_dir"]:
            if frames_json.is_file():
                universe = [f["source"] for f in json.loads(frames_json.read_text())]
            else:  # artifacts deleted by hand: the clip is reported, not scored against its sampled frames
                log.warning("%s: %s is missing; frames the pipeline dropped are not counted", clip_id, frames_json)
        out.append(ClipOutcome(clip_id, ingest["source"], accepted, stage, reason, prediction, universe))
    return out


def _source_aliases(source: str) -> list[str]:
    p = Path(source)
    names = [p.stem, p.name, *(q.name for q in list(p.parents)[:3])]
    return list(dict.fromkeys(n for n in names if n))


def match_clips_to_gt(outcomes: list[ClipOutcome], gt_root: str | Path) -> dict[str, Path]:
    """{clip_id: GT scene} by the clip's source file stem / folder names against GT scene names (a GT
    scene directory's name, or the source folder recorded in its meta)."""
    gts = discover_scenes(gt_root)
    if len(gts) == 1 and len(outcomes) == 1:
        return {outcomes[0].clip_id: next(iter(gts.values()))}
    alias: dict[str, set[str]] = {}
    for name, path in gts.items():
        for a in [name, *scene_aliases(path)[1:3]]:
            alias.setdefault(a, set()).add(name)
    matched = {}
    for o in outcomes:
        hit = next((next(iter(alias[a])) for a in _source_aliases(o.source) if len(alias.get(a, ())) == 1), None)
        if hit is not None:
            matched[o.clip_id] = gts[hit]
    return matched


def evaluate_workdir(
    workdir: str | Path, gt_root: str | Path, clip: str | None = None
) -> list[tuple[ClipOutcome, ClipMetrics]]:
    """Metrics for every clip (those without GT get null metrics); ``clip`` filters by id prefix."""
    outcomes = clip_outcomes(workdir)
    if clip is not None:
        outcomes = [o for o in outcomes if o.clip_id.startswith(clip)]
    gt_of = match_clips_to_gt(outcomes, gt_root)
    results = []
    for o in outcomes:
        gt_path = gt_of.get(o.clip_id)
        if gt_path is None:
            log.info("%s (%s): no GT scene matches", o.clip_id[:8], o.source)
            metrics = ClipMetrics(o.clip_id, o.accepted, o.stage, *([None] * 10))
        else:
            gt = read_scene(gt_path, load_images=False)
            pred: Scene | None = read_scene(o.prediction, load_images=False) if o.prediction else None
            metrics = evaluate_scene(pred, gt, o.universe, clip_id=o.clip_id, accepted=o.accepted, stage=o.stage)
        results.append((o, metrics))
    return results


def yield_summary(outcomes: list[ClipOutcome]) -> Mapping[str, Any]:
    """Share of clips accepted, and per stage how many stopped there."""
    stopped: dict[str, int] = {}
    for o in outcomes:
        if not o.accepted:
            stopped[o.stage] = stopped.get(o.stage, 0) + 1
    n = len(outcomes)
    accepted = sum(o.accepted for o in outcomes)
    return {"clips": n, "accepted": accepted, "yield": accepted / n if n else None, "stopped_at": stopped}
