"""Typed trainer settings from a TOML file and ``--set key=value`` overrides.

Keys are the ``TrainConfig`` field names; nested settings are TOML tables or dotted keys (``optim.lr``,
``sample.frames``, ``loss.matching.queries``). Unknown keys and wrongly typed values are errors.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from annotate.pipeline import read_toml, toml_value
from annotate.trainer.train import TrainConfig
from stages.base import ConfigError, _coerce


def _build(cls: type, data: Mapping[str, Any], where: str) -> Any:
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown keys {unknown}; known keys are {sorted(fields)}")
    kwargs = {}
    for name, value in data.items():
        tp = hints[name]
        key = f"{where}.{name}" if where else name
        if dataclasses.is_dataclass(tp):
            if not isinstance(value, Mapping):
                raise ConfigError(f"{key}: expected a table of settings, got {value!r}")
            kwargs[name] = _build(tp, value, key)
        else:
            kwargs[name] = _coerce(value, tp, key)
    return cls(**kwargs)


def _nest(target: dict[str, Any], dotted: str, value: Any) -> None:
    *parents, leaf = dotted.split(".")
    for p in parents:
        target = target.setdefault(p, {})
        if not isinstance(target, dict):
            raise ConfigError(f"--set {dotted}: {p} is not a table")
    target[leaf] = value


def load_train_config(path: str | Path | None, overrides: Sequence[str] = (), **fields: Any) -> TrainConfig:
    """``TrainConfig`` from a TOML file, then ``overrides`` (``key=value``, TOML values), then ``fields``."""
    return build_config(TrainConfig, path, overrides, **fields)


def build_config(cls: type, path: str | Path | None, overrides: Sequence[str] = (), **fields: Any) -> Any:
    """A config dataclass ``cls`` from a TOML file, then ``overrides``, then ``fields`` (None skipped)."""
    data = read_toml(path)
    for item in overrides:
        key, sep, raw = item.partition("=")
        if not sep or not key.strip():
            raise ConfigError(f"--set expects key=value, got {item!r}")
        _nest(data, key.strip(), toml_value(raw))
    for key, value in fields.items():
        if value is not None:
            _nest(data, key, value)
    return _build(cls, data, "")


def parse_root(spec: str) -> tuple[str, float]:
    """``ROOT[:weight]`` -> (root, weight); weight 1 by default."""
    root, sep, weight = spec.rpartition(":")
    if sep and root and not Path(spec).exists():
        try:
            return root, float(weight)
        except ValueError:
            pass
    return spec, 1.0
