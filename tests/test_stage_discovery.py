"""Built-in stages are found by scanning ``stages/``: each package with a ``stage.py`` is a stage and its
``schema.py`` its manifest schema, so readers learn every schema without importing stage code, a new package
is found with no other edit, and run order comes from the DAG, not from the scan."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import textwrap
from pathlib import Path

import manifests.schema
import stages.registry
from manifests.discovery import find_modules
from manifests.schema import discover_schemas, get_schema
from stages.registry import builtin_modules, load_builtin_stages, registered, topological_order

ROOT = Path(__file__).resolve().parents[1]
PIPELINE = ["ingest", "prefilter", "masks", "matches", "sfm", "mvs", "consistency", "quality", "export"]
#: modules a manifest reader must not need: the stages' heavy dependencies
HEAVY = ("torch", "pycolmap", "cv2")

PROBE_SCHEMA = """
import pyarrow as pa

from manifests.schema import register_schema

PROBE = register_schema("{name}", [pa.field("hits", pa.int64())], version=5)
"""
PROBE_STAGE = """
from stages.base import Stage, StageResult
from stages.registry import register
from {package}.{name}.schema import PROBE


@register
class Probe(Stage):
    name = "{name}"
    schema = PROBE

    def process(self, clip, upstream, ctx):
        return StageResult(columns={{"hits": 1}})
"""


def write_stage_package(root: Path, package: str, name: str) -> None:
    """``root/<package>/<name>/`` with ``__init__.py``, ``schema.py`` and ``stage.py``, plus a helper package
    without a stage, a plain module and a directory without ``__init__.py`` (none of them a stage)."""
    pkg = root / package / name
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text('"""A probe stage."""\n')
    (pkg / "schema.py").write_text(PROBE_SCHEMA.format(name=name))
    (pkg / "stage.py").write_text(PROBE_STAGE.format(package=package, name=name))
    (root / package / "helpers").mkdir()
    (root / package / "helpers" / "__init__.py").write_text("")
    (root / package / "helpers" / "util.py").write_text("")
    (root / package / "loose.py").write_text("")
    (root / package / "bare").mkdir()
    (root / package / "bare" / "stage.py").write_text("raise ImportError('not a package')\n")


def run_python(code: str, *extra_path: Path) -> dict:
    """Run ``code`` in a fresh interpreter with the repository (then ``extra_path``) on its path; its last
    stdout line, parsed as JSON."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), *map(str, extra_path)])}
    out = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(code)],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    return json.loads(out.stdout.strip().splitlines()[-1])


def test_every_built_in_stage_is_a_package_with_a_stage_and_a_schema():
    assert builtin_modules() == [f"stages.{n}.stage" for n in sorted(PIPELINE)]
    assert find_modules("stages", "schema") == [f"stages.{n}.schema" for n in sorted(PIPELINE)]
    assert discover_schemas() == [f"stages.{n}.schema" for n in sorted(PIPELINE)]


def test_reading_the_schemas_imports_no_stage_code():
    got = run_python(
        f"""
        import json, sys
        from manifests.inspect import stages_in
        from manifests.schema import get_schema, registered_stages
        from stages.registry import builtin_modules

        columns = {{name: len(get_schema(name)) for name in {PIPELINE!r}}}
        heavy = sorted(m for m in sys.modules if m.split(".")[0] in {HEAVY!r})
        stage_code = sorted(m for m in sys.modules if m.startswith("stages.") and m.endswith(".stage"))
        print(json.dumps({{"registered": registered_stages(), "columns": columns, "heavy": heavy,
                          "stage_code": stage_code, "builtin": builtin_modules()}}))
        """
    )
    assert got["heavy"] == [] and got["stage_code"] == []
    assert set(PIPELINE) <= set(got["registered"])
    assert got["columns"] == {name: len(get_schema(name)) for name in PIPELINE}
    assert len(got["builtin"]) == len(PIPELINE)


def test_a_new_package_in_stages_is_a_built_in_stage_with_no_other_edit(tmp_path):
    """A directory ``stages/probe/`` elsewhere on the path is one more portion of the ``stages`` namespace:
    its schema is found on first use, its stage module by the scan, and it counts as built-in."""
    write_stage_package(tmp_path, "stages", "probe")
    got = run_python(
        """
        import importlib, json, sys
        from manifests.schema import get_schema, schema_version
        from stages.registry import builtin_modules, registered

        version = schema_version(get_schema("probe"))
        stage_imported = "stages.probe.stage" in sys.modules
        modules = builtin_modules()
        importlib.import_module("stages.probe.stage")
        print(json.dumps({"version": version, "stage_imported": stage_imported, "modules": modules,
                          "run": list(registered(())), "names": get_schema("probe").names[-1:]}))
        """,
        tmp_path,
    )
    assert got["version"] == 5 and got["names"] == ["hits"] and not got["stage_imported"]
    assert got["modules"] == sorted([*builtin_modules(), "stages.probe.stage"])
    assert got["run"] == ["probe"]  # a built-in: no plugin named, and yet in the run


def test_discovery_scans_the_package_it_is_given(tmp_path, monkeypatch):
    write_stage_package(tmp_path, "extra_stages_pkg", "counter")
    monkeypatch.syspath_prepend(str(tmp_path))
    load_builtin_stages()  # into the registry itself, before it is swapped for a copy
    # the probe's stage and schema register into copies of the registries, dropped after the test
    monkeypatch.setattr(stages.registry, "_REGISTRY", dict(stages.registry._REGISTRY))
    monkeypatch.setattr(manifests.schema, "_REGISTRY", dict(manifests.schema._REGISTRY))
    assert builtin_modules("extra_stages_pkg") == ["extra_stages_pkg.counter.stage"]
    assert discover_schemas("extra_stages_pkg") == ["extra_stages_pkg.counter.schema"]
    assert get_schema("counter").names[-1] == "hits"
    assert load_builtin_stages("extra_stages_pkg") == ["extra_stages_pkg.counter.stage"]
    assert "counter" in registered(("extra_stages_pkg",))
    assert "counter" not in registered(())  # a run's built-ins are those of ``stages``


def test_run_order_is_the_dags_whatever_order_the_stages_are_found_in():
    load_builtin_stages()
    stages = registered(())
    assert list(stages) == PIPELINE
    rng = random.Random(7)
    orders = [sorted(PIPELINE), sorted(PIPELINE, reverse=True), PIPELINE[::-1]]
    orders += [rng.sample(PIPELINE, len(PIPELINE)) for _ in range(30)]
    for order in orders:
        assert topological_order({n: stages[n] for n in order}) == PIPELINE, order


def test_each_built_in_stage_carries_the_schema_its_package_declares():
    load_builtin_stages()
    for name, cls in registered(()).items():
        assert cls.__module__ == f"stages.{name}.stage", name
        declared = sys.modules[f"stages.{name}.schema"]
        assert any(value is cls.schema for value in vars(declared).values()), name
        assert cls.schema.equals(get_schema(name), check_metadata=True), name
