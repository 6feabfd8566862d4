"""Train the shipped quality model from ``corpus.parquet``: the corpus rows as a
:class:`~classifiers.holdout.LabelledSet`, the per-kind ensembles with grouped CV at a precision-first
operating point, leave-one-source-out figures, the model directory and its ``model_card.md``.
"""

from __future__ import annotations

import logging
import math
from collections import Counter
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from classifiers.ensemble import EnsembleConfig, QualityModel
from classifiers.features import FEATURE_SCHEMA
from classifiers.holdout import LabelledSet, SourceResult, fit_kinds, leave_one_source_out
from classifiers.training import CVReport, OperatingPoint

log = logging.getLogger(__name__)

__all__ = ["FitResult", "corpus_counts", "fit_corpus", "labelled_set"]


def labelled_set(rows: list[dict[str, Any]], augmented: bool = False) -> LabelledSet:
    """The rows with features and a label (perturbed copies only when ``augmented``) as arrays."""
    use = [
        r for r in rows if r.get("has_features") and r.get("label") is not None and (augmented or not r["augmented"])
    ]
    if not use:
        raise ValueError("the corpus has no labelled clips with features")

    def col(name: str, default: Any = None) -> np.ndarray:
        return np.array([default if r.get(name) is None else r[name] for r in use])

    acc = {k: col(k, math.nan).astype(np.float64) for k in ("auc3", "auc30", "delta125")}
    return LabelledSet(
        x=np.stack([FEATURE_SCHEMA.vector(r) for r in use]),
        y=col("label").astype(int),
        kinds=col("kind"),
        sources=col("source"),
        groups=col("group"),
        reached=np.array([r.get("stage") == "quality" and not r["augmented"] for r in use]),
        rules=col("rules_accept", False).astype(bool),
        accuracy=acc,
        variants=col("variant", "default"),
    )


def _counts(rows: list[dict[str, Any]]) -> dict[str, Any]:
    lab = [r for r in rows if r.get("label") is not None]
    return {
        "rows": len(rows),
        "labelled": len(lab),
        "bad": sum(r["label"] == 0 for r in lab),
        "reached_quality": sum(r.get("stage") == "quality" for r in lab),
        "reached_quality_good": sum(r.get("stage") == "quality" and r["label"] == 1 for r in lab),
        "by_kind": {
            k: {
                "good": sum(r["label"] == 1 for r in lab if r["kind"] == k),
                "bad": sum(r["label"] == 0 for r in lab if r["kind"] == k),
            }
            for k in ("static", "dynamic")
        },
        "stopped_at": dict(Counter(str(r.get("stage")) for r in rows if r.get("stage") != "quality")),
    }


def corpus_counts(rows: list[dict[str, Any]]) -> dict[str, Any]:
    """Rows by variant (kind and label, where they stopped), all variants together, and per source (the
    default variant's clips; labelled, good and reached-quality rows over the variants)."""
    real = [r for r in rows if not r["augmented"]]
    variants = sorted({r["variant"] for r in real}, key=lambda v: (v != "default", v))
    lab = [r for r in real if r.get("label") is not None]
    return {
        "clips": sum(r["variant"] == "default" for r in real),
        "all": _counts(real),
        "variants": {v: _counts([r for r in real if r["variant"] == v]) for v in variants},
        "augmented": len(rows) - len(real),
        "by_source": {
            s: {
                "clips": sum(r["source"] == s and r["variant"] == "default" for r in real),
                "labelled": sum(r["source"] == s for r in lab),
                "good": sum(r["source"] == s and r["label"] == 1 for r in lab),
                "reached_quality": sum(r["source"] == s and r.get("stage") == "quality" for r in lab),
            }
            for s in sorted({r["source"] for r in real})
        },
        "seconds": float(sum(r.get("seconds") or 0.0 for r in real)),
    }


#: Populations the leave-one-source-out figures are given for: clips that reached quality in the default
#: variant (what the stage decides with the stages' checks as shipped) and in the lenient one.
POPULATIONS = ("default", "lenient")


@dataclass
class FitResult:
    """The trained model, its CV reports, how each kind was trained and the leave-one-source-out figures
    ({population: (per-source results, their sum)})."""

    model: QualityModel
    reports: dict[str, CVReport]
    training: dict[str, str]
    loso: dict[str, tuple[list[SourceResult], SourceResult]] = field(default_factory=dict)


def fit_corpus(
    rows: list[dict[str, Any]],
    config: EnsembleConfig,
    folds: int = 5,
    target_precision: float | OperatingPoint = 0.98,
    augmented: bool = False,
    loso: bool = True,
) -> FitResult:
    """Fit on every labelled row; with ``loso``, also hold out each source in turn."""
    data = labelled_set(rows, augmented)
    model, reports, how = fit_kinds(data, config, folds, target_precision)
    out = FitResult(model, reports, how)
    if loso:
        pops = {p: data.reached & (data.variants == p) for p in POPULATIONS}
        out.loso = leave_one_source_out(
            data, config, folds, target_precision, {k: v for k, v in pops.items() if v.any()}
        )
    return out
