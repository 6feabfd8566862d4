"""Save and load a :class:`~classifiers.ensemble.QualityModel` without pickle.

Layout of a model directory::

    model.json              {"format": 1, "feature_schema": {...}, "kinds": {kind: ensemble config},
                             "metadata": {...training metadata...}}
    <kind>/xgboost.ubj      XGBoost's own binary JSON (exact round trip)
    <kind>/random_forest.skops   scikit-learn forest via skops (no pickle), deflated
    <kind>/catboost.cbm     CatBoost's own format
    model_card.md           optional: how the model was made (corpus, counts, CV figures, operating point)

A forest loads only when every type its skops schema names is in :data:`TRUSTED_TYPES`; the feature schema
must equal :data:`~classifiers.features.FEATURE_SCHEMA` (else SchemaMismatchError). ``"default"`` names the
model shipped in the package, :data:`DEFAULT_MODEL_DIR`.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import uuid
import zipfile
from pathlib import Path

import skops.io as sio
from catboost import CatBoostClassifier
from xgboost import XGBClassifier

from classifiers.ensemble import EnsembleConfig, QualityEnsemble, QualityModel
from classifiers.features import FEATURE_SCHEMA, FeatureSchema, SchemaMismatchError

log = logging.getLogger(__name__)

__all__ = [
    "DEFAULT_MODEL_DIR",
    "MODEL_FILE",
    "TRUSTED_TYPES",
    "ModelFormatError",
    "load_model",
    "model_fingerprint",
    "resolve_model_dir",
    "save_model",
    "skops_types",
]

MODEL_FILE = "model.json"
FORMAT = 1
_FILES = {"xgboost": "xgboost.ubj", "random_forest": "random_forest.skops", "catboost": "catboost.cbm"}
#: Every type a random-forest skops file may hold (module.name); a file naming any other is refused.
TRUSTED_TYPES = frozenset(
    {
        "builtins.bool",
        "builtins.dict",
        "builtins.float",
        "builtins.int",
        "builtins.list",
        "builtins.NoneType",
        "builtins.str",
        "builtins.tuple",
        "numpy.dtype",
        "numpy.float64",
        "numpy.int64",
        "numpy.intp",
        "numpy.ndarray",
        "sklearn.ensemble._forest.RandomForestClassifier",
        "sklearn.tree._classes.DecisionTreeClassifier",
        "sklearn.tree._tree.Tree",
    }
)
#: The model shipped inside the package (``quality.model_dir = "default"``).
DEFAULT_MODEL_DIR = Path(__file__).resolve().parent / "models" / "default"


def resolve_model_dir(name: str | Path) -> Path:
    """``"default"`` -> :data:`DEFAULT_MODEL_DIR`; anything else is a path."""
    return DEFAULT_MODEL_DIR if str(name) == "default" else Path(name)


class ModelFormatError(ValueError):
    """A model directory is missing files, has an unknown format or holds unexpected types."""


def model_fingerprint(model_dir: str | Path) -> str:
    """16-hex content hash of every file of a saved model (names and bytes): two directories with the
    same fingerprint score every clip identically. Raises ModelFormatError when there is no model."""
    root = resolve_model_dir(model_dir)
    if not (root / MODEL_FILE).is_file():
        raise ModelFormatError(f"{root} is not a model directory (no {MODEL_FILE})")
    h = hashlib.sha256()
    for path in sorted(p for p in root.rglob("*") if p.is_file()):
        h.update(path.relative_to(root).as_posix().encode() + b"\0")
        h.update(hashlib.sha256(path.read_bytes()).digest())
    return h.hexdigest()[:16]


def save_model(model: QualityModel, out_dir: str | Path) -> Path:
    """Write ``model`` to ``out_dir`` atomically (a temp directory renamed into place; an existing
    directory is replaced)."""
    out = Path(out_dir)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.parent / f".{out.name}.tmp-{uuid.uuid4().hex[:8]}"
    tmp.mkdir()
    try:
        for kind, ens in model.ensembles.items():
            (tmp / kind).mkdir()
            ens.models["xgboost"].save_model(str(tmp / kind / _FILES["xgboost"]))
            sio.dump(
                ens.models["random_forest"], tmp / kind / _FILES["random_forest"], compression=zipfile.ZIP_DEFLATED
            )
            ens.models["catboost"].save_model(str(tmp / kind / _FILES["catboost"]))
        meta = {
            "format": FORMAT,
            "feature_schema": model.schema.to_dict(),
            "kinds": model.config_dict(),
            "metadata": model.metadata,
        }
        (tmp / MODEL_FILE).write_text(json.dumps(meta, indent=1, sort_keys=True, default=float))
        if out.exists():
            old = out.parent / f".{out.name}.old-{uuid.uuid4().hex[:8]}"
            os.replace(out, old)
            os.replace(tmp, out)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    log.info("saved quality model (%s) to %s", ", ".join(model.ensembles), out)
    return out


def skops_types(path: str | Path) -> set[str]:
    """Every type (module.name) the schema of the skops file ``path`` names, at any depth."""
    try:
        with zipfile.ZipFile(path) as z:
            schema = json.loads(z.read("schema.json"))
    except (OSError, KeyError, ValueError, zipfile.BadZipFile) as exc:
        raise ModelFormatError(f"{path} is not a readable skops file ({exc})") from exc
    found: set[str] = set()
    stack = [schema]
    while stack:
        node = stack.pop()
        if isinstance(node, dict):
            if "__class__" in node:
                found.add(f"{node.get('__module__', '')}.{node['__class__']}")
            stack.extend(node.values())
        elif isinstance(node, list):
            stack.extend(node)
    return found


def _load_forest(path: Path) -> object:
    bad = sorted(skops_types(path) - TRUSTED_TYPES)
    untrusted = sio.get_untrusted_types(file=path)
    bad += sorted(set(untrusted) - TRUSTED_TYPES - set(bad))
    if bad:
        raise ModelFormatError(f"{path} holds types outside TRUSTED_TYPES {bad}; refusing to load it")
    return sio.load(path, trusted=untrusted)


def load_model(model_dir: str | Path, expected: FeatureSchema = FEATURE_SCHEMA) -> QualityModel:
    """Read a model directory written by :func:`save_model`; raise :class:`SchemaMismatchError` when its
    feature schema differs from ``expected``, :class:`ModelFormatError` when files are missing."""
    root = resolve_model_dir(model_dir)
    try:
        meta = json.loads((root / MODEL_FILE).read_text())
    except FileNotFoundError:
        raise ModelFormatError(f"{root} is not a quality model directory: {MODEL_FILE} is missing") from None
    if meta.get("format") != FORMAT:
        raise ModelFormatError(f"{root}: model format {meta.get('format')!r}, expected {FORMAT}")
    try:
        schema = FeatureSchema.from_dict(meta["feature_schema"])
    except (KeyError, TypeError, ValueError) as exc:
        raise SchemaMismatchError(f"{root}: unreadable feature schema ({exc})") from exc
    expected.check(schema, what=f"model {root}")
    ensembles = {}
    for kind, cfg in meta["kinds"].items():
        d = root / kind
        missing = [f for f in _FILES.values() if not (d / f).is_file()]
        if missing:
            raise ModelFormatError(f"{d}: missing {missing}")
        xgb = XGBClassifier()
        xgb.load_model(str(d / _FILES["xgboost"]))
        cat = CatBoostClassifier()
        cat.load_model(str(d / _FILES["catboost"]))
        models = {"xgboost": xgb, "random_forest": _load_forest(d / _FILES["random_forest"]), "catboost": cat}
        ensembles[kind] = QualityEnsemble(EnsembleConfig.from_dict(cfg), models)
    return QualityModel(ensembles, schema, dict(meta.get("metadata", {})))
