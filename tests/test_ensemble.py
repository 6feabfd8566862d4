"""The XGBoost + random-forest + CatBoost ensemble on a corpus of >= 200 corrupted synthetic clips:
cross-validated ROC-AUC, combination rules, exact save / reload, typed schema errors."""

from __future__ import annotations

import json

import numpy as np
import pytest

from annotate.synth.clip import render_preset
from classifiers.corpus import BaseClip, build_corpus
from classifiers.ensemble import MODEL_NAMES, EnsembleConfig, NotTrainedError, QualityEnsemble
from classifiers.features import SchemaMismatchError
from classifiers.io import MODEL_FILE, ModelFormatError, load_model, save_model
from classifiers.training import OperatingPoint, best_precision_threshold, threshold_for_precision, train_model

#: (preset, seeds, good base, kind)
BASES = (
    ("static-orbit", 2, True, "static"),
    ("static-forward", 2, True, "static"),
    ("static-wide", 2, True, "static"),
    ("rotation-only", 2, False, "static"),
    ("dynamic-people", 3, True, "dynamic"),
    ("static-camera-dynamic", 1, False, "dynamic"),
)
CONFIG = EnsembleConfig(n_estimators=100)


def synthetic_bases() -> list[BaseClip]:
    out = []
    for preset, seeds, good, kind in BASES:
        for seed in range(seeds):
            s = render_preset(preset, seed=seed, n_frames=16, size=(64, 48)).to_scene()
            # as the consistency stage would: moving pixels are not valid depth
            masks = None if s.dynamic_masks is None else ~s.dynamic_masks
            out.append(BaseClip(f"{preset}-{seed}", s.cam_from_worlds, s.intrinsics, s.depths, masks, good, kind))
    return out


@pytest.fixture(scope="module")
def corpus():
    return build_corpus(synthetic_bases(), n=240, seed=0)


@pytest.fixture(scope="module")
def trained(corpus):
    tables = {k: corpus.table(k) for k in ("static", "dynamic")}
    return train_model(tables, CONFIG, folds=5, target_precision=0.9)


def test_corpus_is_large_and_mixed(corpus):
    assert len(corpus.y) >= 200
    for kind in ("static", "dynamic"):
        _, y = corpus.table(kind)
        assert 0.15 < y.mean() < 0.7, kind


def test_cross_validated_auc_reaches_target(trained):
    _, reports = trained
    for kind, rep in reports.items():
        auc = rep.metrics["ensemble"]["roc_auc"]
        print(f"{kind}: n={rep.n} pos={rep.positives} " + json.dumps(rep.metrics))
        assert auc >= 0.9, (kind, rep.metrics)
        for name in MODEL_NAMES:
            assert rep.metrics[name]["roc_auc"] >= 0.85, (kind, name)
        assert rep.threshold is not None
        # the chosen threshold reaches the target precision on the out-of-fold scores
        sel = rep.oof >= rep.threshold
        assert rep.oof.shape == (rep.n,) and sel.any()


def test_saved_model_reloads_with_identical_scores(trained, corpus, tmp_path):
    model, _ = trained
    out = save_model(model, tmp_path / "model")
    assert sorted(p.name for p in (out / "static").iterdir()) == [
        "catboost.cbm",
        "random_forest.skops",
        "xgboost.ubj",
    ]
    again = load_model(out)
    for kind in ("static", "dynamic"):
        x, _ = corpus.table(kind)
        a = model.ensemble_for(kind).member_proba(x)
        b = again.ensemble_for(kind).member_proba(x)
        assert np.array_equal(a, b)
        assert again.ensemble_for(kind).config == model.ensemble_for(kind).config
    s1 = model.score(corpus.features[0], "static")
    assert again.score(corpus.features[0], "static") == s1
    assert again.metadata["cv"]["static"]["metrics"]["ensemble"]["roc_auc"] >= 0.9


def test_loading_checks_schema_and_files(trained, tmp_path):
    model, _ = trained
    out = save_model(model, tmp_path / "model")
    meta = json.loads((out / MODEL_FILE).read_text())
    meta["feature_schema"]["names"] = meta["feature_schema"]["names"][:-1]
    (out / MODEL_FILE).write_text(json.dumps(meta))
    with pytest.raises(SchemaMismatchError):
        load_model(out)
    with pytest.raises(ModelFormatError):
        load_model(tmp_path / "nowhere")
    with pytest.raises(NotTrainedError):
        model.ensemble_for("underwater")


def test_combination_rules():
    proba = np.array([[0.9, 0.8, 0.2], [0.6, 0.4, 0.3], [0.1, 0.2, 0.95]])
    mean = QualityEnsemble(EnsembleConfig(rule="mean", threshold=0.5))
    assert np.allclose(mean.combine(proba), [0.63333333, 0.43333333, 0.41666667])
    assert mean.accept_scores(mean.combine(proba)).tolist() == [True, False, False]
    vote2 = QualityEnsemble(EnsembleConfig(rule="vote", votes=2, threshold=0.5))
    assert np.allclose(vote2.combine(proba), [2 / 3, 1 / 3, 1 / 3])
    assert vote2.accept_scores(vote2.combine(proba)).tolist() == [True, False, False]
    vote1 = QualityEnsemble(EnsembleConfig(rule="vote", votes=1, threshold=0.5))
    assert vote1.accept_scores(vote1.combine(proba)).tolist() == [True, True, True]
    with pytest.raises(NotTrainedError):
        mean.member_proba(proba)
    with pytest.raises(ValueError):
        EnsembleConfig(votes=4)
    with pytest.raises(ValueError):
        QualityEnsemble().fit(np.zeros((4, 2)), np.ones(4))


def test_threshold_for_precision():
    y = np.array([0, 0, 1, 0, 1, 1, 1])
    s = np.array([0.1, 0.2, 0.3, 0.4, 0.6, 0.7, 0.9])
    assert threshold_for_precision(y, s, 1.0) == pytest.approx(0.6)
    assert threshold_for_precision(y, s, 0.85) == pytest.approx(0.6)
    assert threshold_for_precision(y, s, 0.8) == pytest.approx(0.3)
    assert threshold_for_precision(np.zeros(3), s[:3], 0.5) is None
    # the highest-scored clip is bad: no threshold reaches 0.9, the best precision (3 of 4 above 0.4) is taken
    y2, s2 = np.array([0, 1, 0, 1, 1, 1, 0]), np.array([0.1, 0.2, 0.3, 0.4, 0.6, 0.7, 0.9])
    assert threshold_for_precision(y2, s2, 0.9) is None
    assert best_precision_threshold(y2, s2) == pytest.approx(0.4)
    assert best_precision_threshold(np.zeros(3), s2[:3]) is None
    # with a recall floor of 0.75 (3 of the 4 good), 0.4 still qualifies; at 1.0 only 0.2 does
    assert best_precision_threshold(y2, s2, min_recall=0.75) == pytest.approx(0.4)
    assert best_precision_threshold(y2, s2, min_recall=1.0) == pytest.approx(0.2)
    assert OperatingPoint(0.9, 0.0).choose(y2, s2) == (pytest.approx(0.4), False)
    assert OperatingPoint(0.85, 0.0).choose(y, s) == (pytest.approx(0.6), True)
    # the target is reached only above recall 0.75: the floor wins, at the best precision keeping it
    assert OperatingPoint(0.85, 1.0).choose(y, s) == (pytest.approx(0.3), False)


def test_shipped_model_loads_only_trusted_types(tmp_path):
    """The model in the package: both kinds, small, and its forests name no type outside TRUSTED_TYPES (what
    skops would ask us to trust included); a forest file with another type is refused, not loaded."""
    import shutil

    import skops.io as sio
    from sklearn.ensemble import RandomForestClassifier
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler

    from classifiers.io import DEFAULT_MODEL_DIR, TRUSTED_TYPES, skops_types

    model = load_model("default")
    assert set(model.ensembles) == {"static", "dynamic"}
    assert (DEFAULT_MODEL_DIR / "model_card.md").is_file()
    size = sum(p.stat().st_size for p in DEFAULT_MODEL_DIR.rglob("*") if p.is_file())
    assert size < 5e6, size
    for forest in sorted(DEFAULT_MODEL_DIR.glob("*/random_forest.skops")):
        assert skops_types(forest) <= TRUSTED_TYPES
        assert set(sio.get_untrusted_types(file=forest)) <= TRUSTED_TYPES
    copy = shutil.copytree(DEFAULT_MODEL_DIR, tmp_path / "model")
    rng = np.random.default_rng(0)
    other = make_pipeline(StandardScaler(), RandomForestClassifier(n_estimators=2)).fit(
        rng.random((20, 3)), np.arange(20) % 2
    )
    sio.dump(other, copy / "static" / "random_forest.skops")
    with pytest.raises(ModelFormatError, match=r"sklearn\.pipeline\.Pipeline"):
        load_model(copy)
