"""Assembling a run: the configured pipeline (every registered stage, built-ins and plugins), the
``--stage`` selection and the executor. The CLI and the tests both go through here."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from annotate.runner.budget import Budget
from annotate.runner.executors import Executor, InlineExecutor, LocalExecutor, RayExecutor
from stages.base import ConfigError, Stage
from stages.registry import build_pipeline, load_builtin_stages, load_plugins, registered, resolve_selection


@dataclass(frozen=True)
class RunConfig:
    """Stage configs by section (``{"ingest": {"max_frames": 48}}``) and plugin modules."""

    stages: Mapping[str, Mapping[str, Any]] = field(default_factory=dict)
    plugins: tuple[str, ...] = ()


def read_toml(path: str | Path | None) -> dict[str, Any]:
    """The tables of a TOML file ({} for None); an unreadable file is a ``ConfigError``."""
    if path is None:
        return {}
    try:
        return tomllib.loads(Path(path).read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"cannot read config {path}: {exc}") from exc


def toml_value(raw: str) -> Any:
    """A ``--set`` value parsed as TOML (numbers, booleans, lists, quoted strings), else the string itself."""
    try:
        return tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        return raw


def load_run_config(path: str | Path | None, overrides: Sequence[str] = (), plugins: Sequence[str] = ()) -> RunConfig:
    """Read a TOML config (top-level ``plugins = [...]``, one table per stage) and apply
    ``stage.key=value`` overrides (values are parsed as TOML when they can be, else taken as strings)."""
    data = read_toml(path)
    plugin_list = list(data.pop("plugins", [])) + list(plugins)
    stages: dict[str, dict[str, Any]] = {}
    for section, values in data.items():
        if not isinstance(values, dict):
            raise ConfigError(f"config key {section!r} must be a [table] named after a stage")
        stages[section] = dict(values)
    for item in overrides:
        key, sep, raw = item.partition("=")
        stage, dot, name = key.strip().partition(".")
        if not sep or not dot or not name:
            raise ConfigError(f"--set expects stage.key=value, got {item!r}")
        stages.setdefault(stage, {})[name] = toml_value(raw)
    return RunConfig(stages=stages, plugins=tuple(plugin_list))


def configured_pipeline(config: RunConfig) -> dict[str, Stage]:
    """Every registered stage, configured, in topological order."""
    load_builtin_stages()
    load_plugins(config.plugins)
    stages = registered(config.plugins)
    return build_pipeline(stages, config.stages, stages)


def single_threaded(pipeline: Mapping[str, Stage]) -> dict[str, Stage]:
    """Every stage set to one thread (:meth:`~stages.base.Stage.with_threads`; the config, and so the config
    hash, records it). On one thread each stage's output is a function of its input: two runs write
    byte-identical artifacts, and the local pool packs one task per CPU."""
    return {name: stage.with_threads(1) for name, stage in pipeline.items()}


def select(spec: str, pipeline: Mapping[str, Stage]) -> list[str]:
    return resolve_selection(spec, {n: type(s) for n, s in pipeline.items()})


def make_executor(
    kind: str,
    workers: int,
    ray_address: str | None = None,
    verbosity: int = -1,
    cpus: float | None = None,
    memory_gb: float | None = None,
) -> Executor:
    """``local``: ``workers`` processes (0: this process) whose tasks together ask for at most ``cpus``
    and ``memory_gb`` (default: the machine's); ``ray``: the cluster at ``ray_address`` or a new local one."""
    if kind == "local":
        if workers == 0:
            return InlineExecutor()
        budget = Budget.of_machine(cpus, None if memory_gb is None else memory_gb * 1024)
        return LocalExecutor(workers, verbosity, budget)
    if kind == "ray":
        return RayExecutor(ray_address, workers or None)
    raise ConfigError(f"unknown executor {kind!r} (local or ray)")
