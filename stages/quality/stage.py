"""The ``quality`` stage: geometric features of a clip's reconstruction, the paper's rule checks and,
with a trained model, the XGBoost + random-forest + CatBoost verdict (VGGT-Omega, "Supervised geometric
filtering" and supplement "Annotation Filtering Criteria").

Reads the deepest upstream ``scene/`` (consistency, mvs, sfm: cameras, depths, valid masks), sfm's
``sparse/`` COLMAP model (points, tracks), upstream manifest statistics, and the prefilter's
``scene_dynamics`` to choose the static or the dynamic model. Artifact: ``features.json``
({"features": {...}, "scene_kind", "score", "accept", "rules", "failed_rules", "votes", "deciding"}: ``rules``
maps each rule code to passed / failed / null (its input not reported), ``votes`` each ensemble member to its
P(good) and whether that reaches the ensemble's threshold, empty without a model).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from classifiers.features import FEATURE_SCHEMA, compute_features
from stages.base import ClipInput, Resources, Stage, StageConfig, StageContext, StageResult
from stages.common.colmap_logs import route_colmap_logs
from stages.quality.inputs import load_scene, read_sparse, upstream_stats
from stages.quality.schema import QUALITY
from stages.registry import register

if TYPE_CHECKING:  # XGBoost, CatBoost and skops take seconds to import: only a stage with a model needs them
    from classifiers.ensemble import QualityModel

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Config(StageConfig):
    """Rule thresholds (the paper's SfM heuristics) and the classifier model to apply."""

    model_dir: str | None = "default"  #: model directory; "default": the one shipped in the package; None = rules only
    default_dynamics: Literal["static", "dynamic"] = "static"  #: scene kind when no prefilter verdict exists
    min_registered_ratio: float = 0.995  #: reject below this share of registered frames (paper: 99.5%)
    fov_min_deg: float = 30.0  #: reject a field of view below this, degrees (the paper's plausible range)
    fov_max_deg: float = 120.0  #: reject a field of view above this, degrees
    max_distortion_ratio: float = 0.1  #: reject a larger sfm distortion ratio
    deciding_features: int = 3  #: how many deciding features a rejection reason names


def _scene_kind(upstream: Mapping[str, Mapping[str, Any]], default: str) -> str:
    value = upstream.get("prefilter", {}).get("scene_dynamics")
    if isinstance(value, str) and value.strip().lower() in ("static", "dynamic"):
        return value.strip().lower()
    return default


def _fmt(value: float) -> str:
    return f"{value:.3g}"


#: What each rejection code means.
REASON_CODES = {
    "quality.registered_ratio": "fewer registered frames than min_registered_ratio",
    "quality.fov": "field of view outside [fov_min_deg, fov_max_deg]",
    "quality.distortion_ratio": "lens distortion above max_distortion_ratio",
    "quality.classifier": "the classifier ensemble scores the clip below its threshold",
}


def rule_failures(features: Mapping[str, float], cfg: Config) -> list[tuple[str, str]]:
    """The paper's heuristic checks on registration ratio, field of view and distortion, as (code, reason)
    of each failed one; a check whose input is NaN (not reported upstream) is skipped. The field of view
    is sfm's, else the cameras'."""
    out = []
    reg = features["sfm_registered_ratio"]
    if not math.isnan(reg) and reg < cfg.min_registered_ratio:
        out.append(("quality.registered_ratio", f"registered ratio {_fmt(reg)} < {cfg.min_registered_ratio}"))
    fov = features["sfm_fov_deg"] if not math.isnan(features["sfm_fov_deg"]) else features["fov_deg"]
    if not math.isnan(fov) and not cfg.fov_min_deg <= fov <= cfg.fov_max_deg:
        out.append(("quality.fov", f"field of view {_fmt(fov)} deg outside [{cfg.fov_min_deg}, {cfg.fov_max_deg}]"))
    dist = features["sfm_distortion_ratio"]
    if not math.isnan(dist) and dist > cfg.max_distortion_ratio:
        out.append(("quality.distortion_ratio", f"distortion ratio {_fmt(dist)} > {cfg.max_distortion_ratio}"))
    return out


def scene_features(
    upstream_dirs: Mapping[str, Path], upstream: Mapping[str, Mapping[str, Any]]
) -> tuple[str, Path, dict[str, float]]:
    """(scene stage, scene dir, features) of a clip's reconstruction: the deepest upstream ``scene/``
    (:func:`~stages.quality.inputs.load_scene`), sfm's sparse model and the upstream manifest rows
    ``upstream`` ({stage: row}). Works on any geometry stage's artifacts, also those of a clip that stage
    rejected (its sfm model and scene are written before the checks decide)."""
    stage, scene_path, scene = load_scene(upstream_dirs)
    sparse = None
    if "sfm" in upstream_dirs:
        sparse = read_sparse(Path(upstream_dirs["sfm"]) / "sparse", scene.image_names)
    feats = compute_features(
        scene.cam_from_worlds,
        scene.intrinsics,
        points=None if sparse is None else sparse.points,
        visibility=None if sparse is None else sparse.visibility,
        track_lengths=None if sparse is None else sparse.track_lengths,
        reproj_errors=None if sparse is None else sparse.errors[~np.isnan(sparse.errors)],
        depths=scene.depths,
        masks=scene.masks,
        upstream=upstream_stats(upstream, len(scene)),
    )
    return stage, scene_path, feats


def rule_results(features: Mapping[str, float], cfg: Config) -> dict[str, bool | None]:
    """Each rule code -> True (passed), False (failed) or None (its input is NaN, so it was skipped)."""
    failed = {code for code, _ in rule_failures(features, cfg)}
    fov = features["sfm_fov_deg"] if not math.isnan(features["sfm_fov_deg"]) else features["fov_deg"]
    inputs = {
        "quality.registered_ratio": features["sfm_registered_ratio"],
        "quality.fov": fov,
        "quality.distortion_ratio": features["sfm_distortion_ratio"],
    }
    return {code: None if math.isnan(v) else code not in failed for code, v in inputs.items()}


@register
class QualityStage(Stage):
    name = "quality"
    version = 1
    requires = ("sfm",)
    optional = ("mvs", "consistency", "prefilter")
    Config = Config
    resources = Resources(cpus=1, memory_mb=2048)
    schema = QUALITY
    reason_codes = REASON_CODES

    _model: QualityModel | None = None
    _model_id: str | None = None

    def identity(self) -> Mapping[str, Any]:
        """The model's content hash: retraining into the same model_dir reruns the stage."""
        if self.config.model_dir is None:
            return {}
        from classifiers.io import model_fingerprint

        return {"model": model_fingerprint(self.config.model_dir)}

    def setup(self) -> None:
        """Load the model once per worker (raises SchemaMismatchError / ModelFormatError)."""
        if self.config.model_dir is not None and self._model is None:
            from classifiers.io import load_model, model_fingerprint, resolve_model_dir

            root = resolve_model_dir(self.config.model_dir)
            self._model = load_model(root)
            self._model_id = model_fingerprint(root)
            log.info("quality model %s (%s) loaded", root, self._model_id)

    def process(self, clip: ClipInput, upstream: Mapping[str, Mapping[str, Any]], ctx: StageContext) -> StageResult:
        cfg = self.config
        self.setup()
        route_colmap_logs()
        stage, scene_path, feats = scene_features(ctx.upstream_dirs, upstream)
        kind = _scene_kind(upstream, cfg.default_dynamics)
        rules = rule_failures(feats, cfg)
        failed = [text for _, text in rules]
        codes = [code for code, _ in rules]
        try:
            scene_dir = str(scene_path.resolve().relative_to(Path(ctx.workdir).resolve()))
        except ValueError:
            scene_dir = str(scene_path.resolve())
        columns: dict[str, Any] = {n: (None if math.isnan(v) else v) for n, v in feats.items()}
        columns.update(
            feature_schema_version=FEATURE_SCHEMA.version,
            scene_stage=stage,
            scene_dir=scene_dir,
            scene_kind=kind,
            classifier="none",
            failed_rules="; ".join(failed) or None,
        )
        reasons = list(failed)
        deciding: list[tuple[str, float]] = []
        votes: dict[str, dict[str, Any]] = {}
        accept = not failed
        if self._model is not None:
            score, ok, members = self._model.score(feats, kind)
            vote_at = self._model.ensemble_for(kind).config.threshold
            votes = {k: {"p_good": p, "good": p >= vote_at} for k, p in members.items()}
            columns.update(classifier="ensemble", model_id=self._model_id, score=score)
            columns.update({f"score_{k}": v for k, v in members.items()})
            if not ok:
                deciding = self._model.deciding_features(feats, kind, cfg.deciding_features)
                ecfg = self._model.ensemble_for(kind).config
                need = f"< {ecfg.threshold:.3f}" if ecfg.rule == "mean" else f"(fewer than {ecfg.votes} of 3 votes)"
                named = ", ".join(f"{n}={_fmt(v)}" for n, v in deciding)
                reasons.append(f"classifier score {score:.3f} {need} ({kind} model); deciding: {named}")
                codes.append("quality.classifier")
            accept = accept and ok
        columns["accept"] = accept
        record = {
            "features": {n: (None if math.isnan(v) else v) for n, v in feats.items()},
            "scene_kind": kind,
            "score": columns.get("score"),
            "accept": accept,
            "rules": rule_results(feats, cfg),
            "failed_rules": failed,
            "votes": votes,
            "deciding": deciding,
        }
        (ctx.artifact_dir / "features.json").write_text(json.dumps(record, indent=1, allow_nan=False))
        if not accept:
            return StageResult.rejected("; ".join(reasons), reason_code=codes[0], **columns)
        return StageResult(columns=columns)
