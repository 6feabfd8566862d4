"""Grouped cross-validation, per-kind fitting with the pooled fallback, and leave-one-source-out scoring of
the quality verdict (rules and ensemble) on small labelled sets with known structure."""

from __future__ import annotations

import numpy as np
import pytest

from classifiers.ensemble import EnsembleConfig
from classifiers.features import FEATURE_SCHEMA
from classifiers.holdout import LabelledSet, fit_kinds, leave_one_source_out, score_source
from classifiers.training import cross_validate

CONFIG = EnsembleConfig(n_estimators=30)
F = len(FEATURE_SCHEMA.names)


def labelled(n_per_source: int = 30, sources: int = 4, seed: int = 0, dynamic_share: float = 0.5) -> LabelledSet:
    """Label = feature 0 > 0 (plus 5 % flipped), two rows per group, every row reached quality."""
    rng = np.random.default_rng(seed)
    n = n_per_source * sources
    x = rng.normal(size=(n, F))
    x[1::2] = x[0::2] + rng.normal(scale=0.01, size=(n // 2, F))
    y = (x[:, 0] > 0).astype(int)
    flip = rng.random(n) < 0.05
    y[flip] = 1 - y[flip]
    kinds = np.where(rng.random(n) < dynamic_share, "dynamic", "static")
    src = np.repeat([f"s{i}" for i in range(sources)], n_per_source)
    groups = np.array([f"g{i // 2}" for i in range(n)])
    kinds[1::2] = kinds[0::2]
    acc = {"auc3": np.where(y == 1, 90.0, 30.0), "auc30": np.full(n, 97.0), "delta125": np.full(n, np.nan)}
    return LabelledSet(x, y, kinds, src, groups, np.ones(n, bool), np.ones(n, bool), acc)


def test_grouped_folds_keep_twins_together():
    """Twins (near-identical rows, one group) with random labels: ungrouped folds leak a twin's label into
    training (ROC-AUC far above chance), grouped folds do not."""
    rng = np.random.default_rng(1)
    base = rng.normal(size=(60, F))
    x = np.repeat(base, 2, axis=0) + rng.normal(scale=1e-3, size=(120, F))
    y = np.repeat(rng.integers(0, 2, 60), 2)
    groups = np.repeat(np.arange(60), 2)
    leaky = cross_validate(x, y, CONFIG, folds=5).metrics["random_forest"]["roc_auc"]
    grouped = cross_validate(x, y, CONFIG, folds=5, groups=groups).metrics["random_forest"]["roc_auc"]
    assert leaky > 0.8
    assert abs(grouped - 0.5) < 0.2


def test_fit_kinds_own_and_pooled():
    data = labelled()
    model, reports, how = fit_kinds(data, CONFIG, folds=3, target_precision=0.95)
    assert how == {"static": "own", "dynamic": "own"}
    for kind, rep in reports.items():
        assert rep.metrics["ensemble"]["roc_auc"] > 0.85, kind
        assert model.ensembles[kind].config.threshold == pytest.approx(rep.threshold)
    # two dynamic groups only: the dynamic ensemble is trained on every row
    few = labelled(dynamic_share=0.0)
    kinds = few.kinds.copy()
    kinds[:4] = "dynamic"
    few = LabelledSet(few.x, few.y, kinds, few.sources, few.groups, few.reached, few.rules, few.accuracy)
    _, reports, how = fit_kinds(few, CONFIG, folds=3)
    assert how == {"static": "own", "dynamic": "pooled"} and reports["dynamic"].n == len(few)


def test_score_source_counts_rules_and_ensemble():
    data = labelled(n_per_source=10, sources=1)
    rules = np.ones(len(data), bool)
    rules[:2] = False
    data = LabelledSet(data.x, data.y, data.kinds, data.sources, data.groups, data.reached, rules, data.accuracy)
    ok = data.y.astype(bool).copy()
    ok[np.flatnonzero(data.y == 1)[-1]] = False  # the ensemble rejects one good clip the rules pass
    r = score_source("s0", data, ok)
    good = data.y.astype(bool)
    assert r.n == 10 and r.good == good.sum()
    assert r.rules_accepted == 8 and r.rules_true == (good & rules).sum()
    assert r.accepted == (good & rules & ok).sum() and r.precision == 1.0
    assert r.extra == (rules & ~ok).sum() and r.extra_good == 1
    assert r.recall == pytest.approx(r.true / r.good)


def test_leave_one_source_out_precision():
    data = labelled(n_per_source=40, sources=3)
    half = np.arange(len(data)) % 2 == 0
    pops = {"all": np.ones(len(data), bool), "even": half & (data.sources != "s2")}
    out = leave_one_source_out(data, CONFIG, folds=3, target_precision=0.95, populations=pops)
    results, total = out["all"]
    assert [r.source for r in results] == ["s0", "s1", "s2"]
    assert total.n == len(data) == sum(r.n for r in results)
    assert total.accepted == sum(r.accepted for r in results)
    assert total.precision > 0.85 and total.recall > 0.5
    even, even_total = out["even"]
    assert [r.source for r in even] == ["s0", "s1"] and even_total.n == 40
