"""Provenance and settings: every artifact folder's settings.json reproduces its folder's hash,
``annotate config show --toml`` is a --config file that gives the same hashes, docs/configuration.md is
the current rendering, and the field docs come from where the settings are declared."""

from __future__ import annotations

import json
import tomllib
from pathlib import Path

import plugin_stages  # registers colorstats, summary and gate
import pytest
from runner_helpers import make_image_folder, write_list

from annotate.cli import main
from annotate.pipeline import RunConfig, configured_pipeline, load_run_config
from annotate.runner.driver import config_hashes
from annotate.settings import render_markdown
from stages.base import stable_hash
from stages.fields import field_docs

REPO = Path(__file__).resolve().parents[1]
PLUGIN = ["--plugin", "plugin_stages"]
SETS = ["--set", "ingest.max_side=48", "--set", "colorstats.gain=1.5", "--set", "ingest.target_fps=none"]


def _run(lst: Path, wd: Path, *extra: str) -> int:
    args = ["-q", "run", str(lst), "-w", str(wd), "-j", "0", "--no-progress", "--stage", "ingest,colorstats,summary"]
    return main([*args, *PLUGIN, *extra])


def test_settings_json_reproduces_each_folder_hash_and_toml_round_trips(tmp_path, capsys):
    folders = [make_image_folder(tmp_path / "in" / f"c{i}", n=3, seed=i) for i in range(2)]
    lst = write_list(tmp_path / "videos.txt", folders)
    wd = tmp_path / "w"
    assert _run(lst, wd, *SETS) == 0
    folders_seen = 0
    for art in sorted((wd / "clips").glob("*/*-*")):
        stage, _, folder_hash = art.name.rpartition("-")
        settings = json.loads((art / "settings.json").read_text())
        hashed = {k: settings[k] for k in ("stage", "version", "config", "upstream", "identity") if k in settings}
        assert stable_hash(hashed) == folder_hash == settings["config_hash"], art
        assert settings["stage"] == stage and settings["clip_id"] == art.parent.name
        assert settings["packages"]["pyarrow"] and settings["packages"]["python"].startswith("3.")
        for up, rel in settings["upstream_artifacts"].items():
            assert (wd / rel / "settings.json").is_file() and rel.split("/")[-1].startswith(up)
        folders_seen += 1
    assert folders_seen == 6  # 2 clips x 3 stages
    color = json.loads(next((wd / "clips").glob("*/colorstats-*/settings.json")).read_text())
    assert color["config"]["gain"] == 1.5 and set(color["upstream"]) == {"ingest"}

    # the --toml rendering of those settings is a --config file with the same hashes: the rerun does nothing
    capsys.readouterr()
    assert main(["config", "show", "--toml", *PLUGIN, *SETS]) == 0
    toml_file = tmp_path / "all.toml"
    toml_file.write_text(capsys.readouterr().out)
    assert tomllib.loads(toml_file.read_text())["colorstats"]["gain"] == 1.5
    same = config_hashes(configured_pipeline(load_run_config(toml_file, plugins=["plugin_stages"])))
    assert same == config_hashes(configured_pipeline(load_run_config(None, SETS[1::2], ["plugin_stages"])))
    assert _run(lst, wd, "--config", str(toml_file)) == 0
    assert "nothing to do" in capsys.readouterr().out


def test_default_toml_of_every_built_in_stage_round_trips(tmp_path, capsys):
    assert main(["config", "show", "--toml"]) == 0
    text = capsys.readouterr().out
    (tmp_path / "defaults.toml").write_text(text)
    data = tomllib.loads(text)
    assert list(data)[:3] == ["ingest", "prefilter", "masks"] and data["ingest"]["max_frames"] == 64
    assert "reference_root" not in data["sfm"]  # None by default: left out, a comment names it
    from_file = config_hashes(configured_pipeline(load_run_config(tmp_path / "defaults.toml")))
    assert from_file == config_hashes(configured_pipeline(RunConfig()))


def test_configuration_md_is_the_current_rendering():
    committed = (REPO / "docs" / "configuration.md").read_text()
    fresh = render_markdown(configured_pipeline(RunConfig()))
    assert fresh == committed, "docs/configuration.md is stale: run `make docs`"
    assert "| `max_frames` | `int` | `64` |" in committed and "`sfm.focal_sensitivity`" in committed


def test_field_docs_follow_each_declaration_style():
    from stages.prefilter.stage import Config as PrefilterConfig
    from stages.sfm.stage import Config as SfmConfig

    pre = {f.name: f for f in field_docs(PrefilterConfig)}
    assert pre["cut_offsets"].doc.startswith("dense-pass frames c - o before")  # "#:" lines before the field
    assert pre["cut_offsets"].type == "tuple[int, ...]" and pre["cut_offsets"].default == [1, 2, 4, 8]
    assert pre["cut_min_inliers"].doc.endswith("SIFT/F inliers")  # ... not the next field's lines
    assert pre["stationary_max_motion"].doc.startswith("stationary camera")  # inside a parenthesised default
    sfm = {f.name: f for f in field_docs(SfmConfig)}
    assert sfm["intrinsics"].doc.endswith("reference: known intrinsics from reference_root")  # continuation
    assert sfm["refine"].doc.startswith("bundle-adjust initialiser poses")
    assert sfm["reference_root"].type == "str | None" and sfm["reference_root"].default is None
    # every built-in setting is documented where it is declared
    undocumented = [
        (name, f.name)
        for name, s in configured_pipeline(RunConfig()).items()
        for f in field_docs(s.Config)
        if not f.doc
    ]
    assert undocumented == []
    color = [f.doc for f in field_docs(plugin_stages.ColorConfig)]
    assert color[:2] == ["", "seconds per clip, to make runs long enough to kill"]


def test_config_show_lists_values_and_defaults(capsys):
    assert main(["config", "show", "ingest", "--set", "ingest.max_frames=16"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("[ingest]  version 3") and "= 16 (default 64)" in out and "= 640 " in out
    assert main(["config", "show", "nosuchstage"]) == 2
    assert main(["config", "show", "--set", "ingest.max_frames=many"]) == 2


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    import annotate

    assert capsys.readouterr().out.strip() == f"annotate {annotate.__version__}"
