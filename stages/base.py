"""The stage contract: every stage is a class with a name, a version, the stages it requires, a frozen
dataclass ``Config``, the resources it needs and a manifest schema; its core is ``process``, a function of
(clip, upstream rows, context) that returns a :class:`StageResult`. A stage never knows which executor
runs it.

Failures are exceptions (subclasses of :class:`StageError` where the stage can name the cause); the
runner turns any exception into a ``failed`` row. Verdicts ("this clip is not good enough") are
returned as ``StageResult(Status.REJECTED, reason=...)``. Every rejected and failed row carries a stable
``reason_code``, ``<stage>.<what>`` (:meth:`Stage.reason_code`, :attr:`StageError.code`).
"""

from __future__ import annotations

import abc
import dataclasses
import functools
import hashlib
import json
import re
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Self

import pyarrow as pa

from manifests.schema import Status

__all__ = [
    "REASON_CODE",
    "ClipInput",
    "ConfigError",
    "ConfigGroup",
    "Resources",
    "Stage",
    "StageConfig",
    "StageContext",
    "StageError",
    "StageResult",
    "Status",
    "failure_code",
    "flat",
]


class StageError(Exception):
    """Base of the typed errors a stage raises; the runner records the class name and message, and
    ``<stage>.<code>`` as the failed row's ``reason_code``."""

    #: the failure's code within its stage (lower case, digits and underscores)
    code: ClassVar[str] = "error"


#: A reason code: ``<stage>.<what>``, lower case, digits and underscores.
REASON_CODE = re.compile(r"[a-z][a-z0-9_]*\.[a-z0-9_]+")


def failure_code(stage: str, exc: BaseException) -> str:
    """The ``reason_code`` of a row that failed with ``exc``: ``<stage>.<exc.code>`` for a
    :class:`StageError`, else ``<stage>.error``."""
    return f"{stage}.{exc.code if isinstance(exc, StageError) else StageError.code}"


class ConfigError(ValueError):
    """A stage configuration has an unknown key or a value of the wrong type."""


def _coerce(value: Any, tp: Any, where: str) -> Any:
    """Coerce a TOML value or a ``--set`` string to the annotated type ``tp``."""
    origin = typing.get_origin(tp)
    args = typing.get_args(tp)
    if origin in (typing.Union, types.UnionType):
        if type(None) in args and (value is None or (isinstance(value, str) and value.lower() in ("none", "null"))):
            return None
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(f"{where}: {value!r} matches none of {tp}: {'; '.join(errors)}")
    if origin is typing.Literal:
        if value in args:
            return value
        raise ConfigError(f"{where}: {value!r} is not one of {list(args)}")
    if origin is tuple:
        if isinstance(value, str):
            value = [v.strip() for v in value.split(",") if v.strip()]
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected a list, got {value!r}")
        item = args[0] if args else Any
        return tuple(_coerce(v, item, where) for v in value)
    if tp is Any:
        return value
    if tp is bool:
        if isinstance(value, bool):
            return value
        if isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
        raise ConfigError(f"{where}: expected true/false, got {value!r}")
    if tp is int:
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected an integer, got {value!r}")
        if isinstance(value, int):
            return value
        if isinstance(value, str):
            try:
                return int(value)
            except ValueError:
                pass
        raise ConfigError(f"{where}: expected an integer, got {value!r}")
    if tp is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            return float(value)
        if isinstance(value, str):
            try:
                return float(value)
            except ValueError:
                pass
        raise ConfigError(f"{where}: expected a number, got {value!r}")
    if tp is str:
        if isinstance(value, str):
            return value
        raise ConfigError(f"{where}: expected a string, got {value!r}")
    raise ConfigError(f"{where}: unsupported config type {tp}")


@dataclass(frozen=True)
class ConfigGroup:
    """Base of a group of settings inside a stage config: a field of a :class:`StageConfig` whose type is a
    ``ConfigGroup`` subclass, frozen and typed like the config. Each of its settings has a flat name, unique in
    the stage: the field's own, or the one :func:`flat` gives it."""


def flat(name: str, default: Any) -> Any:
    """A :class:`ConfigGroup` field with ``default`` whose flat name is ``name`` rather than the field's."""
    return field(default=default, metadata={"flat": name})


@dataclass(frozen=True)
class StageConfig:
    """Base of all stage configs: frozen and typed. Subclasses declare documented fields with defaults.

    Only scalars, optional scalars, literals, tuples and groups of them (:class:`ConfigGroup`) are allowed,
    so that a config is plain data: it round-trips through TOML / JSON and hashes canonically. Settings go
    by their flat names (``--set stage.key=value``, a TOML ``[stage]`` table, :meth:`to_dict` and so the
    config hash); a group's settings also by ``group.field`` and as a ``[stage.group]`` table.
    """

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], *, where: str = "") -> Self:
        where = where or cls.__qualname__
        settings = _settings(cls)
        nested = {f"{group}.{name}": flat_name for flat_name, (group, name, _) in settings.items() if group}
        keys: dict[str, tuple[str, Any]] = {}  # flat name -> (the key it was given as, value)
        unknown = []
        for key, value in data.items():
            if isinstance(value, Mapping) and any(k.startswith(f"{key}.") for k in nested):  # a [stage.group] table
                items = [(f"{key}.{k}", v) for k, v in value.items()]
            else:
                items = [(key, value)]
            for name, v in items:
                flat_name = nested.get(name, name)
                if flat_name not in settings:
                    unknown.append(name)
                elif flat_name in keys:
                    raise ConfigError(f"{where}: {flat_name!r} is set twice (as {keys[flat_name][0]!r} and {name!r})")
                else:
                    keys[flat_name] = (name, v)
        if unknown:
            raise ConfigError(f"{where}: unknown keys {sorted(unknown)}; known keys are {sorted(settings)}")
        top: dict[str, Any] = {}
        groups: dict[str, dict[str, Any]] = {}
        for flat_name, (name, value) in keys.items():
            group, field_name, tp = settings[flat_name]
            coerced = _coerce(value, tp, f"{where}.{name}")
            (top if group is None else groups.setdefault(group, {}))[field_name] = coerced
        hints = typing.get_type_hints(cls)
        return cls(**top, **{group: hints[group](**values) for group, values in groups.items()})

    def replace(self, **changes: Any) -> Self:
        """A copy with ``changes``, given by flat name."""
        return type(self).from_dict({**self.to_dict(), **changes})

    def to_dict(self) -> dict[str, Any]:
        """Every setting by its flat name."""
        out = {}
        for flat_name, (group, name, _) in _settings(type(self)).items():
            value = getattr(self if group is None else getattr(self, group), name)
            out[flat_name] = _plain(value)
        return out


@functools.cache
def _settings(cls: type[StageConfig]) -> dict[str, tuple[str | None, str, Any]]:
    """A config class's settings: flat name -> (its group's field name or None, field name, annotated type)."""
    out: dict[str, tuple[str | None, str, Any]] = {}

    def add(flat_name: str, setting: tuple[str | None, str, Any]) -> None:
        if flat_name in out:
            raise TypeError(f"{cls.__qualname__}: two settings have the flat name {flat_name!r}")
        out[flat_name] = setting

    hints = typing.get_type_hints(cls)
    for f in dataclasses.fields(cls):
        tp = hints[f.name]
        if isinstance(tp, type) and issubclass(tp, ConfigGroup):
            group_hints = typing.get_type_hints(tp)
            for g in dataclasses.fields(tp):
                add(g.metadata.get("flat", g.name), (f.name, g.name, group_hints[g.name]))
        else:
            add(f.name, (None, f.name, tp))
    return out


def _plain(value: Any) -> Any:
    if isinstance(value, tuple):
        return [_plain(v) for v in value]
    return value


def stable_hash(payload: Any, length: int = 16) -> str:
    """sha256 of the canonical JSON of ``payload`` (sorted keys, no whitespace), truncated."""
    text = json.dumps(payload, sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(text.encode()).hexdigest()[:length]


@dataclass(frozen=True)
class Resources:
    """What one task of a stage needs; the Ray executor turns this into a resource request."""

    cpus: float = 1.0
    gpus: float = 0.0
    memory_mb: int = 2048


@dataclass(frozen=True)
class ClipInput:
    """One line of the input list: a video file or an image folder.

    ``clip_id`` is deterministic: a uuid5 of the absolute path and a cheap content fingerprint.
    ``duplicate_of`` names the line number of an earlier identical line, if any.
    """

    clip_id: str
    source: str
    line_no: int = 0
    list_file: str = ""
    duplicate_of: int | None = None


@dataclass
class StageResult:
    """What ``process`` returns: a status, a reason for a rejection, the stage's own columns, and the
    reason's stable code (``<stage>.<what>``; see :meth:`Stage.reason_code` for a rejection without one)."""

    status: Status = Status.OK
    reason: str | None = None
    columns: dict[str, Any] = field(default_factory=dict)
    reason_code: str | None = None

    @classmethod
    def rejected(cls, reason: str, *, reason_code: str | None = None, **columns: Any) -> StageResult:
        return cls(Status.REJECTED, reason, dict(columns), reason_code)


@dataclass(frozen=True)
class StageContext:
    """Where a task reads and writes.

    ``artifact_dir`` is a fresh temporary directory owned by this task; the runner renames it into
    ``<workdir>/clips/<clip_id>/<stage>-<config_hash>/`` when ``process`` returns, so artifacts appear
    atomically. ``upstream_dirs`` maps each upstream stage to its (final, absolute) artifact directory.
    """

    workdir: Path
    artifact_dir: Path
    upstream_dirs: Mapping[str, Path]

    def upstream_dir(self, stage: str) -> Path:
        try:
            return self.upstream_dirs[stage]
        except KeyError:
            raise StageError(f"upstream stage {stage!r} has no artifacts for this clip") from None


class Stage(abc.ABC):
    """Base class of a pipeline stage. Subclasses set the class attributes and implement ``process``.

    Instances are cheap and picklable (they hold only the config); heavy state (model weights) is
    created in :meth:`setup`, which the runner calls once per worker process before the first clip.
    """

    name: ClassVar[str]
    version: ClassVar[int] = 1
    requires: ClassVar[tuple[str, ...]] = ()
    #: Stages used when they take part in a run (selected, or already have rows for their current
    #: config): then they run first, their rejection stops the clip, and their config hash is part of
    #: this stage's. Otherwise the stage runs without them (e.g. matches without movable-object masks).
    optional: ClassVar[tuple[str, ...]] = ()
    Config: ClassVar[type[StageConfig]] = StageConfig
    resources: ClassVar[Resources] = Resources()
    schema: ClassVar[pa.Schema]
    #: The codes this stage's rejections carry, each with what it means (docs/configuration.md lists them).
    reason_codes: ClassVar[Mapping[str, str]] = {}

    def __init__(self, config: StageConfig | None = None) -> None:
        config = self.Config() if config is None else config
        if not isinstance(config, self.Config):
            raise ConfigError(f"stage {self.name!r} expects a {self.Config.__name__}, got {type(config).__name__}")
        self.config = config

    def task_resources(self) -> Resources:
        """What one task of this stage asks of its executor under the current config: the class's
        ``resources``, with the threads a config sets counted as cpus (stages with such a setting override
        this). The local executor budgets these across its workers; Ray schedules by them."""
        return self.resources

    def max_cpus(self) -> float:
        """The most CPUs, one thread each, a task of this stage puts to use under the current config: the
        local executor grants up to this many (:meth:`with_threads`) to a task that would otherwise leave
        CPUs idle (fewer tasks ready than CPUs free). A stage raises it above :meth:`task_resources` only
        where more threads cannot change its output beyond what its configured threads already let vary: a
        stage on one thread whose output depends on its threads stays on one. ``math.inf``: as many as are
        free. Default: the request's cpus."""
        return self.task_resources().cpus

    def with_threads(self, threads: int) -> Stage:
        """This stage on ``threads`` CPU threads, within [1, :meth:`max_cpus`]: for a task granted fewer
        CPUs than :meth:`task_resources` asks or more that would otherwise sit idle (the local executor's
        budget), and for ``annotate run --reproducible`` (one thread; there the config hash records it).
        Threads change only speed (beyond the run-to-run variation of multi-threaded libraries); stages
        with a thread setting return a copy with it set. Default: the stage itself."""
        return self

    def _with_config(self, **changes: Any) -> Self:
        """A shallow copy (state from :meth:`setup` shared) whose config has ``changes``."""
        new = object.__new__(type(self))  # not copy.copy: pickling state (__getstate__) is the config only
        new.__dict__.update(self.__dict__)
        new.config = dataclasses.replace(self.config, **changes)
        return new

    def identity(self) -> Mapping[str, Any]:
        """What besides the config decides this stage's output (e.g. the content hash of a model the
        config points at); part of the config hash, so changing it reruns the stage. Default: nothing."""
        return {}

    def reason_code(self, result: StageResult) -> str | None:
        """The ``reason_code`` of ``result``'s row: the result's own, else ``<stage>.rejected`` for a
        rejection (a stage whose rows name the deciding check in a column derives the code from it), else
        None."""
        if result.reason_code is not None or Status(result.status) != Status.REJECTED:
            return result.reason_code
        return f"{self.name}.rejected"

    def outputs_present(self, workdir: Path, row: Mapping[str, Any]) -> bool:
        """Whether an ``ok`` row's outputs outside the workdir's artifact tree still exist (e.g. an
        exported scene somebody deleted, or one :meth:`finalize` withdrew); the driver reruns the stage
        for the clip when not. Default: True."""
        return True

    def finalize(self, workdir: Path, current: Mapping[str, Mapping[str, Any] | None]) -> None:  # noqa: B027
        """Called by the driver once at the end of every run that selected this stage (in the driver's
        process), with each of the run's clip ids mapped to its row for the current config (None when
        it has none, e.g. it stopped upstream). For work across clips, e.g. withdrawing outputs of
        clips the current config no longer accepts. Default: nothing."""

    def setup(self) -> None:  # noqa: B027  (optional hook, deliberately a no-op by default)
        """Load weights / open endpoints. Called once per worker, not per clip."""

    @abc.abstractmethod
    def process(self, clip: ClipInput, upstream: Mapping[str, Mapping[str, Any]], ctx: StageContext) -> StageResult:
        """Run the stage on one clip. ``upstream`` maps every ancestor stage to its manifest row."""

    def __getstate__(self) -> dict[str, Any]:
        return {"config": self.config}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.config = state["config"]

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.config!r})"
