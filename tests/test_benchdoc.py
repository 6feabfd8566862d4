"""docs/benchmarks.md's marked sections: each is written by a script `make bench` runs, the splice replaces
exactly the marked text, and a real benchmark run writes its section with a heading naming its command."""

from __future__ import annotations

import importlib.util
import logging
import shutil
import sys
from pathlib import Path

import pytest

from annotate import benchdoc

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "benchmarks.md"


def load_run_all():
    spec = importlib.util.spec_from_file_location("run_all", ROOT / "benchmarks" / "run_all.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def test_every_marked_section_has_the_script_that_writes_it():
    run_all = load_run_all()
    in_doc = benchdoc.section_names(DOC.read_text())
    written = {s: b for b in run_all.BENCHES for s in b.sections}
    assert set(in_doc) == set(written) | set(run_all.ELSEWHERE)
    for name, bench in written.items():  # the script (or its arguments) names the section it writes
        assert f'"{name}"' in (ROOT / "benchmarks" / bench.script).read_text() or name in bench.args, name
    scripts = {p.name for p in (ROOT / "benchmarks").glob("bench_*.py")}
    assert scripts == {b.script for b in run_all.BENCHES}


def test_only_selects_the_scripts_of_the_named_sections():
    run_all = load_run_all()
    assert [b.sections for b in run_all.select("mvs-speed,model-costs")] == [
        ("model-parity", "model-costs"),
        ("mvs-speed",),
    ]
    with pytest.raises(SystemExit, match="make classifier"):
        run_all.select("quality-loso")
    with pytest.raises(SystemExit, match="unknown section"):
        run_all.select("mvs")


def test_splice_replaces_exactly_the_marked_text_and_is_idempotent(tmp_path, caplog):
    doc = tmp_path / "bench.md"
    head = "# B\n\n<!-- a:begin -->\nkeep a\n<!-- a:end -->\n\ntext\n"
    doc.write_text(head + "<!-- b:begin -->\nold\n| 1 |\n<!-- b:end -->\n\ntail\n")
    assert benchdoc.section_names(doc.read_text()) == ["a", "b"]
    assert benchdoc.splice(doc, "b", "\nheading\n\n| 2 |\n")
    once = doc.read_text()
    assert once == head + "<!-- b:begin -->\nheading\n\n| 2 |\n<!-- b:end -->\n\ntail\n"
    assert benchdoc.splice(doc, "b", "heading\n\n| 2 |")
    assert doc.read_text() == once
    with caplog.at_level(logging.WARNING, logger="annotate.benchdoc"):
        assert not benchdoc.splice(doc, "c", "x")
    assert doc.read_text() == once
    assert "<!-- c:begin -->" in caplog.text and "not written" in caplog.text
    doc.write_text(once + "<!-- a:end -->\n")
    with pytest.raises(ValueError, match="more than once"):
        benchdoc.splice(doc, "a", "x")


def test_a_benchmark_run_writes_its_section_with_a_heading_naming_the_command(tmp_path, monkeypatch, capsys):
    """run_all on the cheapest script: one forward pass of random-weight `tiny` on one frame (about 4 s)."""
    run_all = load_run_all()
    cheap = run_all.Bench(("initialiser-cost",), "bench_initialiser.py", ("cost", "--frames", "1", "--archs", "tiny"),
                          run_all.ONE_THREAD)  # fmt: skip
    monkeypatch.setattr(run_all, "BENCHES", (cheap,))
    doc = tmp_path / "benchmarks.md"
    shutil.copy(DOC, doc)
    before = doc.read_text()
    assert run_all.main(["--only", "initialiser-cost", "--doc", str(doc)]) == 0
    assert "warning" not in capsys.readouterr().out
    text = doc.read_text()
    begin, end = benchdoc.markers("initialiser-cost")
    section = text[text.index(begin) + len(begin) : text.index(end)]
    heading = section.strip().splitlines()[0]
    command = f"OMP_NUM_THREADS=1 python benchmarks/bench_initialiser.py cost --frames 1 --archs tiny --doc {doc}"
    assert heading.startswith(f"Command: `{command}`. Machine: ")
    assert f"torch {benchdoc.torch_version()}" in heading and "Load average at the start: " in heading
    row = next(line for line in section.splitlines() if line.startswith("| tiny |"))
    seconds = float(row.strip("| ").split(" | ")[-1])
    assert row.startswith("| tiny | 1 | cpu | 1 | ") and 0.0 < seconds < 30.0
    outside = before[: before.index(begin)], before[before.index(end) :]
    assert text.startswith(outside[0]) and text.endswith(outside[1])
