"""Training and evaluation of the quality ensemble: stratified k-fold cross-validation (grouped, when clips
share a world: a group never splits across folds) with precision, recall and ROC-AUC per member and for the
ensemble, and the threshold that reaches a target precision.
"""

from __future__ import annotations

import dataclasses
import logging
import platform
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from sklearn.metrics import precision_score, recall_score, roc_auc_score
from sklearn.model_selection import StratifiedGroupKFold, StratifiedKFold

from classifiers.ensemble import MODEL_NAMES, EnsembleConfig, QualityEnsemble, QualityModel
from classifiers.features import FEATURE_SCHEMA

log = logging.getLogger(__name__)

__all__ = [
    "CVReport",
    "OperatingPoint",
    "best_precision_threshold",
    "binary_metrics",
    "cross_validate",
    "threshold_for_precision",
    "train_model",
]


@dataclass
class CVReport:
    """Out-of-fold results. ``metrics[name]`` = {precision, recall, roc_auc} for each member and
    "ensemble" (precision / recall at the config's threshold, members at 0.5); ``oof`` the ensemble's
    out-of-fold scores (n,); ``threshold`` the one :class:`OperatingPoint` chooses (``target_reached``: whether
    it reaches ``target_precision`` above ``min_recall``)."""

    folds: int
    n: int
    positives: int
    metrics: dict[str, dict[str, float | None]] = field(default_factory=dict)
    oof: np.ndarray = field(default_factory=lambda: np.zeros(0))
    target_precision: float | None = None
    threshold: float | None = None
    target_reached: bool | None = None
    min_recall: float | None = None  #: the operating point's recall floor
    #: out-of-fold precision / recall at ``threshold`` on the rows it was chosen on
    threshold_metrics: dict[str, float | None] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d.pop("oof")
        return d


def binary_metrics(y: np.ndarray, scores: np.ndarray, accepted: np.ndarray) -> dict[str, float | None]:
    """precision, recall of ``accepted`` (n,) bool against ``y`` (n,) {0, 1}; ROC-AUC of ``scores``
    (None when y has one class)."""
    auc = float(roc_auc_score(y, scores)) if len(np.unique(y)) == 2 else None
    return {
        "precision": float(precision_score(y, accepted, zero_division=0)),
        "recall": float(recall_score(y, accepted, zero_division=0)),
        "roc_auc": auc,
    }


def threshold_for_precision(y: np.ndarray, scores: np.ndarray, target: float) -> float | None:
    """Among thresholds t (the distinct scores) with precision(scores >= t) >= ``target``, the one with
    the highest recall (the smallest such t); None when no threshold reaches the target."""
    y = np.asarray(y, dtype=int)
    best = None
    for t in np.unique(scores)[::-1]:
        sel = scores >= t
        if y[sel].mean() >= target:
            best = float(t)
    return best


def best_precision_threshold(y: np.ndarray, scores: np.ndarray, min_recall: float = 0.0) -> float | None:
    """Among thresholds t (the distinct scores) whose recall(scores >= t) is at least ``min_recall``, the one
    of the highest precision, the smallest such t among ties (the most recall); None when ``y`` has no
    positive."""
    y = np.asarray(y, dtype=int)
    if not y.any():
        return None
    best, best_p = None, -1.0
    for t in np.unique(scores)[::-1]:
        sel = scores >= t
        p = float(y[sel].mean())
        if y[sel].sum() >= min_recall * y.sum() - 1e-9 and p >= best_p:
            best, best_p = float(t), p
    return best


@dataclass(frozen=True)
class OperatingPoint:
    """How the accept threshold is chosen from out-of-fold scores, precision first: the smallest threshold
    whose precision reaches ``precision`` while its recall is at least ``min_recall``; when none does, the
    one of the highest precision among those keeping that recall."""

    precision: float = 0.98  #: target precision of "accept"
    min_recall: float = 0.0  #: recall the threshold keeps at least (0: none)

    def choose(self, y: np.ndarray, scores: np.ndarray) -> tuple[float | None, bool]:
        """(threshold, whether the target precision is reached) for labels ``y`` and scores (n,)."""
        y = np.asarray(y, dtype=int)
        t = threshold_for_precision(y, scores, self.precision)
        if t is not None and y[scores >= t].sum() >= self.min_recall * y.sum() - 1e-9:
            return t, True
        return best_precision_threshold(y, scores, self.min_recall), False


def _operating(target: float | OperatingPoint | None) -> OperatingPoint | None:
    return OperatingPoint(target) if isinstance(target, int | float) else target


def cross_validate(
    x: np.ndarray,
    y: np.ndarray,
    config: EnsembleConfig | None = None,
    folds: int = 5,
    target_precision: float | OperatingPoint | None = None,
    groups: np.ndarray | None = None,
    operating: np.ndarray | None = None,
) -> CVReport:
    """Stratified ``folds``-fold CV of the ensemble on ``x`` (n, F), ``y`` (n,) {0, 1}. ``groups`` (n,) keeps
    each group's rows in one fold (StratifiedGroupKFold). The threshold (``target_precision``: a precision, or
    an :class:`OperatingPoint`) is chosen on the rows ``operating`` (n,) bool marks (default all)."""
    config = config or EnsembleConfig()
    y = np.asarray(y, dtype=int)
    if groups is None:
        folds = int(min(folds, np.bincount(y, minlength=2).min()))
    else:
        groups = np.asarray(groups)
        per_class = [len(np.unique(groups[y == c])) for c in (0, 1)]
        folds = int(min(folds, *per_class))
    if folds < 2:
        raise ValueError("cross-validation needs at least two good and two bad examples (groups)")
    member = np.zeros((len(y), len(MODEL_NAMES)))
    if groups is None:
        splits = StratifiedKFold(n_splits=folds, shuffle=True, random_state=config.seed).split(x, y)
    else:
        splits = StratifiedGroupKFold(n_splits=folds, shuffle=True, random_state=config.seed).split(x, y, groups)
    ens = QualityEnsemble(config)
    for k, (tr, te) in enumerate(splits):
        if len(np.unique(y[tr])) < 2:
            raise ValueError(f"fold {k + 1} trains on one class only; use fewer folds")
        member[te] = QualityEnsemble(config).fit(x[tr], y[tr]).member_proba(x[te])
        log.debug("fold %d/%d done", k + 1, folds)
    point = _operating(target_precision)
    report = CVReport(folds, len(y), int(y.sum()), target_precision=None if point is None else point.precision)
    report.min_recall = None if point is None else point.min_recall
    for j, name in enumerate(MODEL_NAMES):
        report.metrics[name] = binary_metrics(y, member[:, j], member[:, j] >= 0.5)
    report.oof = ens.combine(member)
    report.metrics["ensemble"] = binary_metrics(y, report.oof, ens.accept_scores(report.oof))
    if point is not None:
        sel = np.ones(len(y), bool) if operating is None else np.asarray(operating, bool)
        report.threshold, report.target_reached = point.choose(y[sel], report.oof[sel])
        if report.threshold is not None:
            ys, ss = y[sel], report.oof[sel]
            report.threshold_metrics = binary_metrics(ys, ss, ss >= report.threshold)
    return report


def train_model(
    tables: Mapping[str, tuple[np.ndarray, ...]],
    config: EnsembleConfig | None = None,
    folds: int = 5,
    target_precision: float | OperatingPoint | None = None,
) -> tuple[QualityModel, dict[str, CVReport]]:
    """Cross-validate, then fit on all rows, one ensemble per scene kind in ``tables`` ({kind: (x, y)}, or
    (x, y, groups) for grouped folds, or (x, y, groups, operating) to choose the threshold on the rows
    ``operating`` marks; see :func:`cross_validate`).

    With ``target_precision`` and the "mean" rule, each kind's threshold becomes the CV threshold that
    reaches it (kept at the config's when none does). Metadata records sizes, CV figures and versions.
    """
    import catboost
    import sklearn
    import xgboost

    config = config or EnsembleConfig()
    model = QualityModel(schema=FEATURE_SCHEMA)
    reports: dict[str, CVReport] = {}
    for kind, table in tables.items():
        x, y = table[0], table[1]
        groups = table[2] if len(table) > 2 else None
        operating = table[3] if len(table) > 3 else None
        report = cross_validate(x, y, config, folds, target_precision, groups=groups, operating=operating)
        cfg = config
        if report.threshold is not None and config.rule == "mean":
            cfg = dataclasses.replace(config, threshold=report.threshold)
        model.ensembles[kind] = QualityEnsemble(cfg).fit(x, y)
        reports[kind] = report
        log.info("%s: %d clips, CV ensemble %s", kind, len(y), report.metrics["ensemble"])
    model.metadata = {
        "created_at": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "cv": {k: r.to_dict() for k, r in reports.items()},
        "versions": {
            "python": platform.python_version(),
            "xgboost": xgboost.__version__,
            "catboost": catboost.__version__,
            "sklearn": sklearn.__version__,
        },
    }
    return model, reports
