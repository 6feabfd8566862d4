"""Build the corpus: materialise the planned clips batch by batch, run the pipeline on them up to the quality
stage (without the pre-filter, so that clips it would stop are reconstructed too), label every clip from its
ground truth and rewrite ``corpus.parquet``. Two variants: ``default`` (the stages' checks as shipped) on
every clip, then ``lenient`` (sfm's and consistency's checks off) on the clips a check stopped, so that the
quality stage sees bad reconstructions with dense depth. Resumable: (clip, variant) rows in the table are
not run again, and each workdir's manifests skip finished stages of clips run before a kill.

Layout of ``OUT``: the inputs (:mod:`annotate.qcorpus.inputs`), ``<variant>.toml`` (its settings), the
workdirs ``work/`` and ``work-lenient/``, ``corpus.parquet`` and ``build.jsonl`` (one line per batch).
"""

from __future__ import annotations

import json
import logging
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from annotate.qcorpus.inputs import materialise
from annotate.qcorpus.label import LabelRule, clip_rows
from annotate.qcorpus.plan import CorpusItem, CorpusPlan, plan_items
from annotate.qcorpus.table import CORPUS_FILE, read_corpus, write_corpus

log = logging.getLogger(__name__)

__all__ = [
    "LENIENT_TOML",
    "PIPELINE_STAGES",
    "PIPELINE_TOML",
    "VARIANTS",
    "BuildSummary",
    "build_corpus",
    "item_columns",
    "lenient_candidate",
]

#: Stages the corpus runs: the pipeline up to quality, without the pre-filter.
PIPELINE_STAGES = ("ingest", "masks", "matches", "sfm", "mvs", "consistency", "quality")

#: Settings of the corpus run: configs/sample.toml's frame cap and lighter PatchMatch with a smaller window, frames
#: of at most 320 px, so a clip costs well under a minute on one busy core; rules only in quality.
PIPELINE_TOML = """\
# Pipeline settings of the quality-classifier corpus (annotate classifier corpus): small clips, a light
# PatchMatch, the quality stage without a model (its features and rule checks are what the corpus records).
[ingest]
max_frames = 24
max_side = 320

[mvs]
window_radius = 2
num_sources = 3

[quality]
model_dir = "none"
"""

#: The same with every sfm check and consistency's valid-pixel floor off (and no cross-checking mapper): what
#: the quality stage would see behind looser upstream checks. Its own rule checks still apply.
LENIENT_TOML = (
    PIPELINE_TOML
    + """
[sfm]
min_registered_ratio = 0.0
min_fov_deg = 0.0
max_fov_deg = 180.0
max_distortion_ratio = 1e9
max_homography_ratio = 2.0
min_median_parallax_deg = 0.0
max_reprojection_error = 1e9
min_pair_consistency = 0.0
min_focal_sensitivity = 0.0
cross_check_below = 0.0
min_mapper_agreement = 0.0
max_rotation_uncertainty_deg = 1e9
max_direction_uncertainty_deg = 1e9
max_focal_uncertainty_pct = 1e9

[consistency]
min_valid_fraction = 0.0
"""
)

#: variant -> (settings, workdir name)
VARIANTS = {"default": (PIPELINE_TOML, "work"), "lenient": (LENIENT_TOML, "work-lenient")}


def lenient_candidate(row: dict[str, Any]) -> bool:
    """A default-variant row whose clip a geometry stage's check stopped: the lenient variant runs it."""
    return row.get("variant", "default") == "default" and row.get("status") == "rejected" and row.get("stage") in (
        "sfm", "mvs", "consistency",
    )  # fmt: skip


@dataclass
class BuildSummary:
    """What a build did and the table's totals."""

    planned: int = 0  #: planned clips
    kept: int = 0  #: (clip, variant) rows already in the table
    ran: int = 0  #: (clip, variant) runs now
    seconds: float = 0.0
    rows: int = 0  #: (clip, variant) rows in the table
    clips: int = 0  #: planned clips with a default-variant row
    reconstructed: int = 0  #: rows with features and a label
    bad: int = 0  #: of those, label 0

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


def item_columns(item: CorpusItem, variant: str = "default") -> dict[str, Any]:
    """The item's facts as corpus columns."""
    return {
        "variant": variant,
        "name": item.name,
        "source": item.source,
        "group": item.group,
        "kind": item.kind,
        "seed": item.seed,
        "n_frames": item.n_frames,
        "width": item.size[0],
        "height": item.size[1],
        "crf": item.crf,
        "augmented": False,
    }


def _totals(rows: list[dict[str, Any]], summary: BuildSummary) -> None:
    real = [r for r in rows if not r["augmented"]]
    summary.rows = len(real)
    summary.clips = sum(1 for r in real if r["variant"] == "default")
    summary.reconstructed = sum(1 for r in real if r.get("label") is not None)
    summary.bad = sum(1 for r in real if r.get("label") == 0)


def build_corpus(
    out: str | Path,
    plan: CorpusPlan,
    shared: str | Path,
    *,
    workers: int = 1,
    batch: int = 12,
    limit: int | None = None,
    rule: LabelRule | None = None,
    report: Callable[[str], None] = print,
) -> BuildSummary:
    """Extend ``OUT/corpus.parquet`` with the planned clips it lacks (at most ``limit``), ``batch`` at a time,
    on ``workers`` local worker processes (0: this process), every stage on one thread."""
    from annotate.inputs import parse_list
    from annotate.pipeline import configured_pipeline, load_run_config, make_executor, single_threaded
    from annotate.runner.driver import Driver, workdir_lock

    rule = rule or LabelRule()
    out = Path(out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    shared = Path(shared).resolve()
    for variant, (text, _) in VARIANTS.items():
        toml = out / f"{variant}.toml"
        if not toml.is_file() or toml.read_text() != text:
            toml.write_text(text)
    (out / "plan.json").write_text(json.dumps({**asdict(plan), "label_rule": asdict(rule)}, indent=1))
    table = out / CORPUS_FILE
    rows = [r for r in read_corpus(table) if r["augmented"] or r.get("status") != "failed"]  # failed: retried
    items = plan_items(plan)
    missing_cases = sorted({i.source for i in items if i.real and not (shared / i.source).is_dir()})
    for case in missing_cases:
        report(f"(skipping {case}: not under {shared})")
    items = [i for i in items if not (i.real and i.source in missing_cases)]
    summary = BuildSummary(planned=len(items))
    t_all = time.perf_counter()
    executor = make_executor("local", workers)
    try:
        for variant in plan.variants:
            done = {r["name"] for r in rows if not r["augmented"] and r["variant"] == variant}
            if variant == "default":
                todo = [i for i in items if i.name not in done]
            else:
                stopped = {r["name"] for r in rows if not r["augmented"] and lenient_candidate(r)}
                todo = [i for i in items if i.name in stopped and i.name not in done]
            summary.kept += len(done)
            if limit is not None:
                todo = todo[: max(0, limit - summary.ran)]
            text, wd = VARIANTS[variant]
            pipeline = single_threaded(configured_pipeline(load_run_config(out / f"{variant}.toml")))
            workdir = out / wd
            with workdir_lock(workdir):
                for start in range(0, len(todo), batch):
                    chunk = todo[start : start + batch]
                    t0 = time.perf_counter()
                    paths = [(materialise(out, item, shared), item) for item in chunk]
                    t_render = time.perf_counter() - t0
                    lst = out / "batch.txt"
                    lst.write_text("".join(f"{p}\n" for p, _ in paths))
                    Driver(pipeline, list(PIPELINE_STAGES), workdir, executor, flush_seconds=0.0).run(parse_list(lst))
                    by_src = {str(Path(p).resolve()): item for p, item in paths}
                    labelled = clip_rows(workdir, out / "gt", {s: i.name for s, i in by_src.items()}, rule)
                    for src, item in by_src.items():
                        row = labelled.get(src, {"name": item.name, "stage": None, "has_features": False})
                        rows.append({**row, **item_columns(item, variant)})
                    write_corpus(table, rows)
                    dt = time.perf_counter() - t0
                    summary.ran += len(chunk)
                    _totals(rows, summary)
                    with (out / "build.jsonl").open("a") as fh:
                        line = {"variant": variant, "clips": len(chunk), "seconds": dt, "render_seconds": t_render}
                        fh.write(json.dumps(line) + "\n")
                    report(
                        f"{variant} batch {start // batch + 1}: {len(chunk)} clips in {dt:.0f} s (render "
                        f"{t_render:.0f} s); corpus {summary.rows} rows, {summary.reconstructed} reconstructed, "
                        f"{summary.bad} bad"
                    )
    finally:
        executor.close()
    summary.seconds = time.perf_counter() - t_all
    _totals(rows, summary)
    return summary
