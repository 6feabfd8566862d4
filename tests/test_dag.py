"""Stage registry, ``--stage`` resolution and typed configs."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from annotate.pipeline import load_run_config
from annotate.runner.driver import config_hashes
from stages.base import ConfigError, Stage, StageConfig, StageResult
from stages.registry import DAGError, resolve_selection, topological_order


@dataclass(frozen=True)
class _Cfg(StageConfig):
    k: int = 1
    name: str | None = None
    items: tuple[str, ...] = ("a",)
    flag: bool = False


def _stage(stage_name, deps=()):
    class S(Stage):
        name = stage_name
        requires = tuple(deps)
        Config = _Cfg

        def process(self, clip, upstream, ctx):
            return StageResult()

    S.__qualname__ = f"S_{stage_name}"
    return S


DAG = {
    s.name: s
    for s in [_stage("a"), _stage("b", ["a"]), _stage("c", ["b"]), _stage("d", ["a"]), _stage("e", ["c", "d"])]
}


def test_topological_order_and_selection():
    order = topological_order(DAG)
    assert order.index("a") < order.index("b") < order.index("c") < order.index("e")
    assert order.index("d") < order.index("e")
    assert resolve_selection("all", DAG) == order
    assert resolve_selection("c", DAG) == ["c"]
    assert resolve_selection("c,a", DAG) == ["a", "c"]
    assert resolve_selection("d+", DAG) == ["d", "e"]
    assert resolve_selection("b+", DAG) == ["b", "c", "e"]


def test_bad_selections_and_cycles():
    with pytest.raises(DAGError, match="unknown stage 'zz'"):
        resolve_selection("zz", DAG)
    with pytest.raises(DAGError, match="no stage"):
        resolve_selection(" , ", DAG)
    cyc = {"x": _stage("x", ["y"]), "y": _stage("y", ["x"])}
    with pytest.raises(DAGError, match="cycle"):
        topological_order(cyc)


def test_config_rejects_unknown_keys_and_coerces_types():
    with pytest.raises(ConfigError, match="unknown keys"):
        _Cfg.from_dict({"kk": 1})
    with pytest.raises(ConfigError, match="integer"):
        _Cfg.from_dict({"k": "abc"})
    cfg = _Cfg.from_dict({"k": "3", "name": "none", "items": "x,y", "flag": "true"})
    assert cfg == _Cfg(k=3, name=None, items=("x", "y"), flag=True)
    with pytest.raises(AttributeError):  # frozen
        cfg.k = 4  # type: ignore[misc]


def test_run_config_overrides(tmp_path):
    f = tmp_path / "c.toml"
    f.write_text('plugins = ["p"]\n[ingest]\nmax_frames = 10\n')
    rc = load_run_config(f, ["ingest.max_side=320", "ingest.target_fps=2.5", "x.name=hello"])
    assert rc.plugins == ("p",)
    assert rc.stages["ingest"] == {"max_frames": 10, "max_side": 320, "target_fps": 2.5}
    assert rc.stages["x"] == {"name": "hello"}
    with pytest.raises(ConfigError):
        load_run_config(None, ["nodot=1"])


def test_config_hash_changes_downstream_only():
    pipe = {n: DAG[n]() for n in topological_order(DAG)}
    h1 = config_hashes(pipe)
    assert h1 == config_hashes({n: DAG[n]() for n in topological_order(DAG)})  # stable
    pipe["c"] = DAG["c"](_Cfg(k=2))
    h2 = config_hashes(pipe)
    changed = {n for n in h1 if h1[n] != h2[n]}
    assert changed == {"c", "e"}
