"""``model_card.md`` of a model trained on the corpus, and the leave-one-source-out table (also written into
section :data:`SECTION` of ``docs/benchmarks.md`` by :mod:`annotate.benchdoc`)."""

from __future__ import annotations

import json
import time
from typing import Any

from annotate.qcorpus.fit import FitResult
from classifiers.ensemble import MODEL_NAMES
from classifiers.holdout import SourceResult
from classifiers.io import TRUSTED_TYPES

__all__ = ["SECTION", "loso_table", "loso_tables", "model_card"]

#: the section of docs/benchmarks.md that holds the leave-one-source-out tables
SECTION = "quality-loso"


def _f(v: float | None, digits: int = 3) -> str:
    return "–" if v is None else f"{v:.{digits}f}"


def _acc(r: SourceResult) -> str:
    a = r.extra_accuracy
    if not r.extra:
        return "–"
    return f"{_f(a.get('auc3'), 1)} / {_f(a.get('auc30'), 1)} / {_f(a.get('delta125'), 1)}"


def loso_table(results: list[SourceResult], total: SourceResult) -> str:
    """Markdown: per held-out source, the clips that reached quality, precision / recall of "accept" with the
    rules alone and with the ensemble, and the clips the ensemble rejects that the rules pass."""
    head = (
        "| held-out source | clips | good | rules: accepted | rules: precision | rules: recall | accepted | "
        "precision | recall | ensemble rejects, rules pass (good) | their median AUC@3 / AUC@30 / δ<1.25 |\n"
        "|---|---|---|---|---|---|---|---|---|---|---|\n"
    )
    lines = []
    for r in [*results, total]:
        name = "**all**" if r is total else f"`{r.source}`"
        lines.append(
            f"| {name} | {r.n} | {r.good} | {r.rules_accepted} | {_f(r.rules_precision)} | {_f(r.rules_recall)} | "
            f"{r.accepted} | {_f(r.precision)} | {_f(r.recall)} | {r.extra} ({r.extra_good}) | {_acc(r)} |"
        )
    return head + "\n".join(lines) + "\n"


#: population -> what its table shows
POPULATION_TITLES = {
    "default": "Clips that reached quality with the stages' checks as shipped (the stage's real inputs)",
    "lenient": "Clips that reached quality only with sfm's and consistency's checks off (lenient variant)",
}


def loso_tables(fit: FitResult) -> str:
    """One leave-one-source-out table per population, each under its title."""
    parts = []
    for pop, (results, total) in fit.loso.items():
        parts.append(f"{POPULATION_TITLES.get(pop, pop)}:\n\n{loso_table(results, total)}")
    return "\n".join(parts)


def _cv_table(fit: FitResult) -> str:
    lines = [
        "| kind | trained on | clips | good | folds | member | precision | recall | ROC-AUC |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for kind, rep in fit.reports.items():
        for name in (*MODEL_NAMES, "ensemble"):
            m = rep.metrics[name]
            lines.append(
                f"| {kind} | {fit.training.get(kind, 'own')} rows | {rep.n} | {rep.positives} | {rep.folds} | {name} | "
                f"{_f(m['precision'])} | {_f(m['recall'])} | {_f(m['roc_auc'])} |"
            )
    return "\n".join(lines) + "\n"


def model_card(fit: FitResult, counts: dict[str, Any], context: dict[str, Any]) -> str:
    """The card's Markdown. ``context``: corpus path, build seconds, pipeline settings, label rule, command."""
    ops = []
    for kind, ens in fit.model.ensembles.items():
        rep = fit.reports[kind]
        c = ens.config
        tm = rep.threshold_metrics
        floor = f" while keeping recall ≥ {rep.min_recall:g}" if rep.min_recall else ""
        how = (
            f"the smallest threshold whose out-of-fold precision reaches {rep.target_precision}{floor}"
            if rep.target_reached
            else f"no threshold reaches precision {rep.target_precision}{floor}: the one of the highest "
            f"out-of-fold precision that keeps recall ≥ {rep.min_recall or 0:g}"
        )
        ops.append(
            f"- `{kind}`: mean of the three members' P(good) ≥ **{c.threshold:.3f}** ({how}, on the clips the "
            f"classifier decides: those that reach quality and pass its rules; there precision "
            f"{_f(tm.get('precision'))}, recall {_f(tm.get('recall'))}); {c.n_estimators} trees, depth {c.max_depth}"
        )
    by_source = "\n".join(
        f"| `{s}` | {v['clips']} | {v['labelled']} | {v['good']} | {v['reached_quality']} |"
        for s, v in counts["by_source"].items()
    )
    loso = loso_tables(fit) or "(not run)\n"
    lines = []
    for variant, c in counts["variants"].items():
        k = c["by_kind"]
        stopped = ", ".join(f"{st} {n}" for st, n in sorted(c["stopped_at"].items(), key=lambda kv: -kv[1])) or "none"
        lines.append(
            f"- `{variant}` variant: {c['rows']} clips, {c['labelled']} reconstructed and labelled: "
            f"{c['labelled'] - c['bad']} good, {c['bad']} bad (static {k['static']['good']} / {k['static']['bad']}, "
            f"dynamic {k['dynamic']['good']} / {k['dynamic']['bad']}); {c['reached_quality']} reached the quality stage "
            f"({c['reached_quality_good']} of them good); stopped before quality: {stopped}."
        )
    a = counts["all"]
    variants = "\n".join(lines)
    return f"""# Quality model `default`

The XGBoost + random forest + CatBoost ensembles (one per scene kind) that the quality stage applies by
default (`quality.model_dir = "default"`; `"none"` keeps the rule checks only). Trained on
{time.strftime("%Y-%m-%d", time.gmtime())} by

    {context["command"]}

## Corpus

`annotate classifier corpus` ({context["corpus"]}): the pipeline's own outputs, run up to quality without the
pre-filter on synthetic clips (every preset and four dynamic variants, many seeds, 8–12 frames at 160×120 to
224×168 and a few of `make run`'s size, 16–24 frames at 256×192 or 320×240; half of them lossy H.264) and
frame subsets of the real cases with ground truth. A clip is **good**
when its cameras reach AUC@30 ≥ {context["rule"]["auc30_min"]:g} and AUC@3 ≥ {context["rule"]["auc3_min"]:g}
and, where the GT has depth, δ<1.25 ≥ {context["rule"]["delta_min"]:g} % on its valid pixels. Clips a
geometry stage (sfm, mvs, consistency) rejected after reconstructing them are kept as negatives (label 0)
with features computed from that stage's artifacts. Every clip runs with the stages' checks as shipped
(`default`); the clips a check stopped run again with sfm's checks and consistency's valid-pixel floor off
(`lenient`), which gives the quality stage bad reconstructions with dense depth to learn from.

- {counts["clips"]} clips; {a["rows"]} rows over the variants, {a["labelled"]} reconstructed and labelled
  ({a["labelled"] - a["bad"]} good, {a["bad"]} bad).
{variants}
- Pipeline time of the clips: {counts["seconds"] / 3600:.1f} h of stage time; corpus build wall time
  {context["build_seconds"] / 3600:.1f} h on the 2-core VM shared with other jobs, one worker.
- Perturbed copies (augmentation) used: {context["augmented"]}.
- Pipeline settings (`default`): `{context["pipeline"]}`; `lenient` adds `{context["lenient"]}`.

| source | clips | labelled | good | reached quality |
|---|---|---|---|---|
{by_source}

## Training

Grouped stratified {max((r.folds for r in fit.reports.values()), default=0)}-fold cross-validation: the clips of one
world (one render seed, one real case) never split across folds. Out-of-fold figures at each member's 0.5 and
the ensemble's chosen threshold:

{_cv_table(fit)}
Operating point, precision first (a mildly ambiguous clip is discarded):

{chr(10).join(ops)}

## Leave-one-source-out

Each preset and each real case held out in turn; the model is refit on the rest (operating point by inner
grouped CV) and the quality stage's verdict (its rules, then the ensemble) on the held-out clips that reached
quality is scored against the GT label. "Rules" is the stage without a model; the last two columns are the
clips the ensemble rejects that the rules pass (how many of them are good) and their median GT accuracy.

{loso}
## Files

`static/` and `dynamic/`: `xgboost.ubj` (XGBoost's binary JSON), `catboost.cbm` (CatBoost's format),
`random_forest.skops` (skops; loading refuses any type outside `classifiers.io.TRUSTED_TYPES`:
{", ".join(f"`{t}`" for t in sorted(TRUSTED_TYPES))}). `model.json`: format, feature schema
v{context["schema_version"]}, ensemble configs, training metadata.
"""


def context_json(context: dict[str, Any]) -> str:
    return json.dumps(context, indent=1, default=str)
