"""The stage registry and the DAG: which stages exist, in which order they run, and how a
``--stage`` selection resolves.

The built-in stages are the packages ``stages/<name>/`` that hold a ``stage`` module (found by scanning,
:func:`builtin_modules`); each registers its stage class on import with :func:`register`, as a plugin
module does with its own :class:`~stages.base.Stage` subclasses. Run order comes from the DAG alone.
"""

from __future__ import annotations

import importlib
from collections.abc import Iterable, Mapping, Sequence

from manifests.discovery import BUILTIN_PACKAGE, find_modules
from manifests.schema import declare_stage_schema
from stages.base import ConfigError, Stage

_REGISTRY: dict[str, type[Stage]] = {}


class DAGError(ValueError):
    """A stage selection or the stage graph itself is invalid."""


def register(stage_cls: type[Stage]) -> type[Stage]:
    """Register a stage class (usable as a decorator). Re-registering the same class is a no-op."""
    name = stage_cls.name
    old = _REGISTRY.get(name)
    if old is not None and old is not stage_cls and old.__qualname__ != stage_cls.__qualname__:
        raise DAGError(f"two different stages are named {name!r}: {old} and {stage_cls}")
    _REGISTRY[name] = stage_cls
    return stage_cls


def builtin_modules(package: str = BUILTIN_PACKAGE) -> list[str]:
    """The modules of the built-in stages, ``<package>.<name>.stage`` for every subpackage that has one,
    alphabetically (run order is :func:`topological_order`'s)."""
    return find_modules(package, "stage")


def load_builtin_stages(package: str = BUILTIN_PACKAGE) -> list[str]:
    """Import the built-in stage modules (each registers its stages); returns their names."""
    modules = builtin_modules(package)
    for mod in modules:
        importlib.import_module(mod)
    return modules


def load_plugins(modules: Iterable[str]) -> None:
    """Import plugin modules; each registers its stages on import with :func:`register`."""
    for mod in modules:
        try:
            importlib.import_module(mod)
        except ImportError as exc:
            raise DAGError(f"cannot import plugin module {mod!r}: {exc}") from exc


def registered(plugins: Iterable[str] | None = None) -> dict[str, type[Stage]]:
    """Registered stage classes in topological order (upstream first, ties by registration).

    With ``plugins``, only the built-in stages (:func:`builtin_modules`) and those defined in the named
    plugin modules (or their submodules): a run's pipeline is what its config names, not whatever happens to
    be imported.
    """
    stages = dict(_REGISTRY)
    if plugins is not None:
        allowed = (*builtin_modules(), *plugins)
        stages = {
            n: c
            for n, c in stages.items()
            if any(c.__module__ == m or c.__module__.startswith(m + ".") for m in allowed)
        }
    return {name: stages[name] for name in topological_order(stages)}


def topological_order(stages: Mapping[str, type[Stage]]) -> list[str]:
    """Stage names, each after every stage it requires or (when present) optionally uses: depth first from
    each stage in ``stages``' order, so the order ``stages`` lists them in breaks the DAG's ties. The
    built-in stages leave none (each uses the one before it), so their order is the DAG's alone."""
    order: list[str] = []
    state: dict[str, int] = {}

    def visit(name: str, path: tuple[str, ...]) -> None:
        if state.get(name) == 2:
            return
        if state.get(name) == 1:
            raise DAGError(f"stage dependency cycle: {' -> '.join((*path, name))}")
        if name not in stages:
            raise DAGError(f"stage {path[-1]!r} requires unknown stage {name!r}")
        state[name] = 1
        for dep in stages[name].requires:
            visit(dep, (*path, name))
        for dep in stages[name].optional:
            if dep in stages:
                visit(dep, (*path, name))
        state[name] = 2
        order.append(name)

    for name in stages:
        visit(name, ())
    return order


def all_deps(stage: type[Stage], stages: Mapping[str, type[Stage]]) -> tuple[str, ...]:
    """Required and (registered) optional dependencies of a stage."""
    return (*stage.requires, *(d for d in stage.optional if d in stages))


def ancestors(
    name: str, stages: Mapping[str, type[Stage]], deps: Mapping[str, Sequence[str]] | None = None
) -> list[str]:
    """Every stage ``name`` depends on, directly or not, in topological order. ``deps`` gives the
    dependencies in force per stage (default: required and optional)."""
    deps = deps if deps is not None else {n: all_deps(c, stages) for n, c in stages.items()}
    seen: set[str] = set()
    stack = list(deps[name])
    while stack:
        dep = stack.pop()
        if dep not in seen:
            seen.add(dep)
            stack.extend(deps[dep])
    return [s for s in topological_order(stages) if s in seen]


def descendants(name: str, stages: Mapping[str, type[Stage]]) -> list[str]:
    return [s for s in topological_order(stages) if name in ancestors(s, stages)]


def resolve_selection(spec: str, stages: Mapping[str, type[Stage]]) -> list[str]:
    """Resolve ``--stage`` to stage names in run order.

    ``all``; ``NAME``; ``A,B`` (a list); ``NAME+`` (NAME and everything downstream of it).
    Items combine: ``ingest,sfm+``.
    """
    order = topological_order(stages)
    chosen: set[str] = set()
    for item in (s.strip() for s in spec.split(",")):
        if not item:
            continue
        if item == "all":
            chosen.update(order)
            continue
        plus = item.endswith("+")
        name = item[:-1] if plus else item
        if name not in stages:
            raise DAGError(f"unknown stage {name!r}; stages are: {', '.join(order)}")
        chosen.add(name)
        if plus:
            chosen.update(descendants(name, stages))
    if not chosen:
        raise DAGError("no stage selected")
    return [s for s in order if s in chosen]


def build_pipeline(
    names: Iterable[str], configs: Mapping[str, Mapping[str, object]], stages: Mapping[str, type[Stage]]
) -> dict[str, Stage]:
    """Instantiate stages with their configs (unknown stage sections are an error). Each stage class's
    ``schema`` must be the one declared for its name (a :class:`~manifests.schema.SchemaError` otherwise)."""
    unknown = sorted(set(configs) - set(stages))
    if unknown:
        raise ConfigError(f"config has sections for unknown stages {unknown}")
    names = list(names)
    for n in names:
        declare_stage_schema(n, stages[n].schema)
    return {n: stages[n](stages[n].Config.from_dict(configs.get(n, {}), where=n)) for n in names}
