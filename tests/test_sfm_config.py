"""The sfm stage's grouped settings: each one is set by its flat name, by ``group.field`` or in a
``[sfm.group]`` table to the same effect, the config hash covers the flat view, and a config round-trips."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from annotate.pipeline import configured_pipeline, load_run_config
from annotate.runner.driver import stage_hash
from stages.base import ConfigError, ConfigGroup, StageConfig, flat, stable_hash
from stages.sfm.config import Config
from stages.sfm.stage import SfmStage

#: hash of the default config's flat view; it is part of every workdir's sfm config hash, so a change
#: reruns sfm everywhere and must be deliberate (a new setting or default)
DEFAULT_FLAT_HASH = "84abf6eee061f260"


def test_the_default_config_hashes_as_the_flat_settings_do():
    flat_view = Config().to_dict()
    assert all(not isinstance(v, dict) for v in flat_view.values())
    assert len(flat_view) == 57
    assert stable_hash(flat_view) == DEFAULT_FLAT_HASH


@pytest.mark.parametrize(
    ("data", "where", "value"),
    [
        ({"refine_rounds": 3}, ("refine", "rounds"), 3),
        ({"refine.rounds": "3"}, ("refine", "rounds"), 3),
        ({"refine": {"rounds": 3}}, ("refine", "rounds"), 3),
        ({"mapper": "global"}, ("mapper", "kind"), "global"),
        ({"mapper": {"kind": "global"}}, ("mapper", "kind"), "global"),
        ({"refine": "false"}, ("initialiser", "refine_poses"), False),
        ({"keyframes": False}, ("keyframes", "enabled"), False),
        ({"init": "always", "initialiser": "reference"}, ("initialiser", "mode"), "always"),
        ({"min_fov_deg": 20}, ("checks", "min_fov_deg"), 20.0),
        ({"cross_check_retries": 2}, ("cross_check", "retries"), 2),
        ({"num_threads": 1}, ("num_threads",), 1),
    ],
)
def test_a_setting_by_any_of_its_names(data, where, value):
    cfg = Config.from_dict(data)
    got = cfg
    for name in where:
        got = getattr(got, name)
    assert got == value and type(got) is type(value)
    assert Config.from_dict(cfg.to_dict()) == cfg
    assert cfg.replace() == cfg and cfg != Config()


def test_every_form_gives_one_config_hash():
    hashes = {
        stage_hash(SfmStage(Config.from_dict(d)), {"matches": "m"})
        for d in ({"keyframe_max_gap": 6}, {"keyframes.max_gap": 6}, {"keyframes": {"max_gap": 6}})
    }
    assert len(hashes) == 1
    assert hashes != {stage_hash(SfmStage(Config()), {"matches": "m"})}


def test_set_and_toml_tables_reach_the_stage(tmp_path):
    toml = tmp_path / "c.toml"
    toml.write_text("[sfm]\nmin_fov_deg = 20.0\n[sfm.refine]\nrounds = 1\n[sfm.initialiser]\nmode = 'essential'\n")
    rc = load_run_config(toml, ["sfm.keyframe_max_gap=6", "sfm.cross_check.retries=3", "sfm.mapper=global"])
    cfg = configured_pipeline(rc)["sfm"].config
    assert (cfg.checks.min_fov_deg, cfg.refine.rounds, cfg.initialiser.mode) == (20.0, 1, "essential")
    assert (cfg.keyframes.max_gap, cfg.cross_check.retries, cfg.mapper.kind) == (6, 3, "global")


def test_bad_settings_are_named():
    with pytest.raises(ConfigError, match=r"unknown keys \['refine.roundz'\]"):
        Config.from_dict({"refine": {"roundz": 1}})
    with pytest.raises(ConfigError, match="unknown keys"):
        Config.from_dict({"rounds": 1})
    with pytest.raises(ConfigError, match="'refine_rounds' is set twice"):
        Config.from_dict({"refine_rounds": 1, "refine.rounds": 2})
    with pytest.raises(ConfigError, match=r"sfm\.keyframes\.max_gap: expected an integer"):
        Config.from_dict({"keyframes.max_gap": "x"}, where="sfm")
    with pytest.raises(ConfigError, match=r"needs sfm\.initialiser_weights"):
        Config.from_dict({"initialiser": "vggt"})


@dataclass(frozen=True)
class _Group(ConfigGroup):
    size: int = flat("k", 1)  #: a setting whose flat name is k


@dataclass(frozen=True)
class _Clash(StageConfig):
    k: int = 0  #: another setting named k
    group: _Group = _Group()  #: the group


def test_two_settings_cannot_share_a_flat_name():
    with pytest.raises(TypeError, match="two settings have the flat name 'k'"):
        _Clash.from_dict({})
