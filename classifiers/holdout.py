"""Fitting the per-kind ensembles on a labelled corpus of pipeline outputs, and leave-one-source-out
evaluation of the quality stage's verdict (rule checks and ensemble together) against the GT label.

Arrays are row-aligned over n corpus clips: ``x`` (n, F) features in FEATURE_SCHEMA order; ``y`` (n,) {0, 1};
``kinds``, ``sources`` and ``groups`` (n,) str; ``reached`` (n,) bool, the clip reached the quality stage;
``rules`` (n,) bool, the quality stage's rule checks passed (False where it did not run); ``accuracy``
{"auc3", "auc30", "delta125"} (n,) float GT accuracy, NaN where unknown; ``variants`` (n,) str or None.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from classifiers.ensemble import EnsembleConfig, QualityModel
from classifiers.training import CVReport, OperatingPoint, train_model

log = logging.getLogger(__name__)

__all__ = ["LabelledSet", "SourceResult", "fit_kinds", "leave_one_source_out"]

KINDS = ("static", "dynamic")


@dataclass(frozen=True)
class LabelledSet:
    """A labelled corpus as row-aligned arrays (see the module docstring)."""

    x: np.ndarray
    y: np.ndarray
    kinds: np.ndarray
    sources: np.ndarray
    groups: np.ndarray
    reached: np.ndarray
    rules: np.ndarray
    accuracy: Mapping[str, np.ndarray] = field(default_factory=dict)
    variants: np.ndarray | None = None  #: (n,) str, the pipeline settings a clip ran with (None: one kind)

    def __len__(self) -> int:
        return len(self.y)

    def subset(self, m: np.ndarray) -> LabelledSet:
        return LabelledSet(
            self.x[m], self.y[m], self.kinds[m], self.sources[m], self.groups[m], self.reached[m], self.rules[m],
            {k: v[m] for k, v in self.accuracy.items()}, None if self.variants is None else self.variants[m],
        )  # fmt: skip


def _fits(y: np.ndarray, groups: np.ndarray, min_groups: int) -> bool:
    return all(len(np.unique(groups[y == c])) >= min_groups for c in (0, 1))


def fit_kinds(
    data: LabelledSet,
    config: EnsembleConfig | None = None,
    folds: int = 5,
    target_precision: float | OperatingPoint | None = None,
) -> tuple[QualityModel, dict[str, CVReport], dict[str, str]]:
    """One ensemble per scene kind, grouped CV and a threshold chosen on the rows the classifier decides in
    use (reached quality, rules passed). A kind with fewer than ``folds`` groups of either class is trained
    on the rows of every kind (its rows alone cannot be cross-validated). Returns (model, CV reports, {kind:
    "own" | "pooled"})."""
    tables: dict[str, tuple[np.ndarray, ...]] = {}
    how: dict[str, str] = {}
    operating = data.reached & data.rules
    for kind in KINDS:
        m = data.kinds == kind
        if _fits(data.y[m], data.groups[m], folds):
            how[kind] = "own"
        elif _fits(data.y, data.groups, folds):
            m = np.ones(len(data), bool)
            how[kind] = "pooled"
        else:
            continue
        tables[kind] = (data.x[m], data.y[m], data.groups[m], operating[m])
    if not tables:
        raise ValueError(f"no scene kind has {folds} groups of good and of bad clips")
    model, reports = train_model(tables, config, folds=folds, target_precision=target_precision)
    model.metadata["training"] = how
    return model, reports, how


@dataclass
class SourceResult:
    """The quality stage's verdict on one held-out source's clips that reached it: ``n`` clips, ``good`` by
    the GT label; with the rules alone and with the ensemble too, clips accepted and accepted good; the
    clips the ensemble rejects that the rules pass (``extra``), the good ones among them, and their median
    GT accuracy."""

    source: str
    n: int = 0
    good: int = 0
    rules_accepted: int = 0
    rules_true: int = 0
    accepted: int = 0
    true: int = 0
    extra: int = 0
    extra_good: int = 0
    extra_accuracy: dict[str, float | None] = field(default_factory=dict)

    @staticmethod
    def _ratio(a: int, b: int) -> float | None:
        return a / b if b else None

    @property
    def precision(self) -> float | None:
        return self._ratio(self.true, self.accepted)

    @property
    def recall(self) -> float | None:
        return self._ratio(self.true, self.good)

    @property
    def rules_precision(self) -> float | None:
        return self._ratio(self.rules_true, self.rules_accepted)

    @property
    def rules_recall(self) -> float | None:
        return self._ratio(self.rules_true, self.good)

    def add(self, other: SourceResult) -> None:
        for f in ("n", "good", "rules_accepted", "rules_true", "accepted", "true", "extra", "extra_good"):
            setattr(self, f, getattr(self, f) + getattr(other, f))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        for p in ("precision", "recall", "rules_precision", "rules_recall"):
            d[p] = getattr(self, p)
        return d


def _median(v: np.ndarray) -> float | None:
    v = v[np.isfinite(v)]
    return float(np.median(v)) if len(v) else None


def verdicts(model: QualityModel, data: LabelledSet) -> np.ndarray:
    """(n,) bool: the ensemble of each row's kind accepts it (a kind the model lacks uses another's)."""
    out = np.zeros(len(data), bool)
    for kind in np.unique(data.kinds):
        m = data.kinds == kind
        ens = model.ensembles.get(str(kind)) or next(iter(model.ensembles.values()))
        out[m] = ens.accept(data.x[m])
    return out


def score_source(
    source: str, data: LabelledSet, ensemble_ok: np.ndarray, scored: np.ndarray | None = None
) -> SourceResult:
    """The verdict figures of ``data``'s rows ``scored`` marks (default: those that reached quality), given the
    ensemble's verdicts."""
    m = data.reached if scored is None else np.asarray(scored, bool)
    y, rules, ok = data.y[m].astype(bool), data.rules[m], ensemble_ok[m]
    accept = rules & ok
    extra = rules & ~ok
    r = SourceResult(
        source, int(m.sum()), int(y.sum()), int(rules.sum()), int((rules & y).sum()), int(accept.sum()),
        int((accept & y).sum()), int(extra.sum()), int((extra & y).sum()),
    )  # fmt: skip
    r.extra_accuracy = {k: _median(v[m][extra]) for k, v in data.accuracy.items()}
    return r


def leave_one_source_out(
    data: LabelledSet,
    config: EnsembleConfig | None = None,
    folds: int = 5,
    target_precision: float | OperatingPoint | None = None,
    populations: Mapping[str, np.ndarray] | None = None,
) -> dict[str, tuple[list[SourceResult], SourceResult]]:
    """For each source in turn, fit on every other row (operating point by inner grouped CV) and score the
    held-out source's rows of each population ({name: (n,) bool}; default {"reached": data.reached}).
    Returns {population: (per-source results of the sources it has rows of, their sum)}."""
    populations = {"reached": data.reached} if populations is None else dict(populations)
    out: dict[str, tuple[list[SourceResult], SourceResult]] = {k: ([], SourceResult("all")) for k in populations}
    scored_any = np.any(np.stack(list(populations.values())), axis=0)
    for source in sorted(set(data.sources[scored_any].tolist())):
        test = data.sources == source
        model, _, _ = fit_kinds(data.subset(~test), config, folds, target_precision)
        held = data.subset(test)
        ok = verdicts(model, held)
        for name, mask in populations.items():
            if not mask[test].any():
                continue
            r = score_source(source, held, ok, mask[test])
            log.info("held out %s (%s): %s", source, name, r.to_dict())
            out[name][0].append(r)
            out[name][1].add(r)
    return out
