"""The quality classifier: XGBoost, a random forest and CatBoost, each giving P(good | features),
combined by a configurable rule; one ensemble per scene kind (static / dynamic clips).

Inputs are feature matrices (n, F) float64 in :data:`classifiers.features.FEATURE_SCHEMA` order, NaN
for missing features (all three libraries accept NaN natively). Labels: 1 = good reconstruction.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np
from catboost import CatBoostClassifier
from sklearn.ensemble import RandomForestClassifier
from xgboost import XGBClassifier

from classifiers.features import FEATURE_SCHEMA, FeatureSchema

log = logging.getLogger(__name__)

__all__ = ["MODEL_NAMES", "EnsembleConfig", "NotTrainedError", "QualityEnsemble", "QualityModel", "SceneKind"]

#: The ensemble's members, in column order of :meth:`QualityEnsemble.member_proba`.
MODEL_NAMES = ("xgboost", "random_forest", "catboost")
SceneKind = Literal["static", "dynamic"]


class NotTrainedError(RuntimeError):
    """A model was asked for scores before it was fitted or loaded, or lacks the requested scene kind."""


@dataclass(frozen=True)
class EnsembleConfig:
    """How the members are trained and how their probabilities combine."""

    rule: Literal["mean", "vote"] = "mean"  #: mean probability vs threshold, or k-of-3 member votes
    threshold: float = 0.5  #: accept when score >= threshold ("mean"); a member's vote threshold ("vote")
    votes: int = 2  #: members that must vote good ("vote" rule), 1..3
    n_estimators: int = 200  #: trees (XGBoost, random forest) / iterations (CatBoost)
    max_depth: int = 4  #: tree depth of XGBoost and CatBoost; the forest grows full trees
    learning_rate: float = 0.1  #: XGBoost and CatBoost step size
    min_samples_leaf: int = 2  #: random forest leaf size
    seed: int = 0  #: random seed of every member
    threads: int = 1  #: threads per member (OpenMP spin-waits badly on a busy machine)

    def __post_init__(self) -> None:
        if self.rule not in ("mean", "vote") or not 1 <= self.votes <= 3 or not 0.0 <= self.threshold <= 1.0:
            raise ValueError(f"bad ensemble config: {self}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> EnsembleConfig:
        unknown = sorted(set(data) - set(cls.__dataclass_fields__))
        if unknown:
            raise ValueError(f"unknown ensemble config keys {unknown}")
        return cls(**data)


def _members(cfg: EnsembleConfig) -> dict[str, Any]:
    return {
        "xgboost": XGBClassifier(
            n_estimators=cfg.n_estimators,
            max_depth=cfg.max_depth,
            learning_rate=cfg.learning_rate,
            tree_method="hist",
            n_jobs=cfg.threads,
            random_state=cfg.seed,
            eval_metric="logloss",
        ),
        "random_forest": RandomForestClassifier(
            n_estimators=cfg.n_estimators,
            min_samples_leaf=cfg.min_samples_leaf,
            n_jobs=cfg.threads,
            random_state=cfg.seed,
        ),
        "catboost": CatBoostClassifier(
            iterations=cfg.n_estimators,
            depth=cfg.max_depth,
            learning_rate=cfg.learning_rate,
            random_seed=cfg.seed,
            thread_count=cfg.threads,
            verbose=False,
            allow_writing_files=False,
        ),
    }


@dataclass
class QualityEnsemble:
    """Three fitted members and the rule combining them."""

    config: EnsembleConfig = field(default_factory=EnsembleConfig)
    models: dict[str, Any] = field(default_factory=dict)

    def fit(self, x: np.ndarray, y: np.ndarray) -> QualityEnsemble:
        """Fit every member on ``x`` (n, F) and binary ``y`` (n,); both classes must be present."""
        y = np.asarray(y, dtype=int)
        if len(np.unique(y)) != 2:
            raise ValueError(f"training needs good and bad examples; labels are {sorted(set(y.tolist()))}")
        self.models = _members(self.config)
        for name, model in self.models.items():
            model.fit(np.asarray(x, dtype=np.float64), y)
            log.debug("fitted %s on %d rows", name, len(y))
        # A threaded forest sums its trees' votes in arbitrary order (last-bit differences); predict serially.
        self.models["random_forest"].set_params(n_jobs=1)
        return self

    def member_proba(self, x: np.ndarray) -> np.ndarray:
        """(n, 3) P(good) per member, columns in :data:`MODEL_NAMES` order."""
        if set(self.models) != set(MODEL_NAMES):
            raise NotTrainedError("the ensemble has not been fitted or loaded")
        x = np.atleast_2d(np.asarray(x, dtype=np.float64))
        return np.stack([self.models[n].predict_proba(x)[:, 1].astype(np.float64) for n in MODEL_NAMES], axis=1)

    def combine(self, proba: np.ndarray) -> np.ndarray:
        """(n,) ensemble score in [0, 1] from member probabilities (n, 3): their mean ("mean"), or the
        share of members with probability >= threshold ("vote")."""
        if self.config.rule == "mean":
            return proba.mean(axis=1)
        return (proba >= self.config.threshold).mean(axis=1)

    def score(self, x: np.ndarray) -> np.ndarray:
        return self.combine(self.member_proba(x))

    def accept_scores(self, scores: np.ndarray) -> np.ndarray:
        """(n,) bool verdicts from ensemble scores."""
        if self.config.rule == "mean":
            return scores >= self.config.threshold
        return scores * len(MODEL_NAMES) >= self.config.votes - 1e-9

    def accept(self, x: np.ndarray) -> np.ndarray:
        return self.accept_scores(self.score(x))


@dataclass
class QualityModel:
    """One ensemble per scene kind, the feature schema they were trained on and training metadata."""

    ensembles: dict[str, QualityEnsemble] = field(default_factory=dict)
    schema: FeatureSchema = FEATURE_SCHEMA
    metadata: dict[str, Any] = field(default_factory=dict)

    def ensemble_for(self, kind: str) -> QualityEnsemble:
        try:
            return self.ensembles[kind]
        except KeyError:
            raise NotTrainedError(f"the model has no {kind!r} ensemble (it has {sorted(self.ensembles)})") from None

    def score(self, features: Mapping[str, float | None], kind: str) -> tuple[float, bool, dict[str, float]]:
        """(ensemble score, accepted, member probabilities) of one clip's feature dict."""
        ens = self.ensemble_for(kind)
        proba = ens.member_proba(self.schema.vector(features)[None, :])
        s = ens.combine(proba)
        return float(s[0]), bool(ens.accept_scores(s)[0]), dict(zip(MODEL_NAMES, map(float, proba[0]), strict=True))

    def config_dict(self) -> dict[str, Any]:
        return {k: asdict(e.config) for k, e in self.ensembles.items()}

    def deciding_features(self, features: Mapping[str, float | None], kind: str, k: int = 3) -> list[tuple[str, float]]:
        """The ``k`` features that push this clip hardest towards "bad" in the XGBoost member (its SHAP
        contributions, most negative first), as (name, feature value)."""
        import xgboost

        x = self.schema.vector(features)[None, :]
        booster = self.ensemble_for(kind).models["xgboost"].get_booster()
        contrib = booster.predict(xgboost.DMatrix(x), pred_contribs=True)[0, :-1]
        order = np.argsort(contrib, kind="stable")[:k]
        return [(self.schema.names[i], float(x[0, i])) for i in order if contrib[i] < 0]
