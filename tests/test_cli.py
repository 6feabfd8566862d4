"""The ``annotate`` command line end to end (in-process through ``annotate.cli.main``)."""

from __future__ import annotations

import json
import re

import pytest
from runner_helpers import make_image_folder, write_list

from annotate.cli import COMMANDS, main


def _run_ingest(lst, wd) -> int:
    """The ingest stage over ``lst`` in this process, small frames."""
    args = ["-q", "run", str(lst), "-w", str(wd), "-j", "0", "--no-progress", "--stage", "ingest"]
    return main([*args, "--set", "ingest.max_side=32"])


@pytest.fixture()
def workdir(tmp_path):
    folders = [make_image_folder(tmp_path / "in" / f"c{i}", n=3, seed=i) for i in range(3)]
    lst = write_list(tmp_path / "videos.txt", [*folders, tmp_path / "in" / "missing.mp4"])
    wd = tmp_path / "w"
    assert _run_ingest(lst, wd) == 1  # the missing clip failed
    return lst, wd


def test_every_command_has_help(capsys):
    for cmd in COMMANDS:
        with pytest.raises(SystemExit) as exc:
            main([cmd, "--help"])
        assert exc.value.code == 0
    assert "usage" in capsys.readouterr().out


def test_status_json_and_rerun_says_nothing_to_do(workdir, capsys):
    lst, wd = workdir
    capsys.readouterr()
    assert main(["status", str(wd), "--json"]) == 0
    status = json.loads(capsys.readouterr().out)
    assert set(status) == {"ingest"}
    assert {k: status["ingest"][k] for k in ("ok", "rejected", "failed")} == {"ok": 3, "rejected": 0, "failed": 1}
    assert status["ingest"]["seconds"] >= 0
    [reason] = status["ingest"]["reasons"]
    assert (reason["code"], reason["status"], reason["count"]) == ("ingest.media_not_found", "failed", 1)
    assert reason["example"].startswith("MediaNotFound: no such file")
    assert _run_ingest(lst, wd) == 1
    out = capsys.readouterr().out.splitlines()
    assert "ran 1 task" in out[0]  # only the failed clip is retried
    assert out[-1].startswith("FAILED: 1 clip(s) stopped on an error (ingest 1)") and str(wd) in out[-1]
    assert main(["status", "-w", str(wd)]) == 0
    out = capsys.readouterr().out
    assert "ingest       failed   x1     ingest.media_not_found  MediaNotFound" in out


def test_manifest_commands(workdir, capsys):
    _, wd = workdir
    capsys.readouterr()
    assert (
        main(
            [
                "manifest",
                "query",
                str(wd),
                "SELECT status, count(*) AS n FROM ingest GROUP BY status ORDER BY status",
                "--json",
            ]
        )
        == 0
    )
    assert json.loads(capsys.readouterr().out) == [{"status": "failed", "n": 1}, {"status": "ok", "n": 3}]
    assert main(["manifest", "show", str(wd), "ingest", "--json"]) == 0
    rows = [json.loads(line) for line in capsys.readouterr().out.splitlines()]
    assert len(rows) == 4 and all(len(r["clip_id"]) == 36 for r in rows)
    assert sorted(r["n_frames"] for r in rows if r["status"] == "ok") == [3, 3, 3]
    assert main(["manifest", "stats", str(wd), "ingest", "--json"]) == 0
    stats = {s["column"]: s for s in json.loads(capsys.readouterr().out)}
    assert stats["n_frames"]["min"] == 3 and stats["n_frames"]["nulls"] == 1
    assert main(["manifest", "validate", str(wd)]) == 0
    assert "4 current, 0 superseded: ok" in capsys.readouterr().out
    assert main(["manifest", "compact", str(wd)]) == 0
    assert main(["manifest", "validate", str(wd), "--json"]) == 0
    report = json.loads(capsys.readouterr().out.splitlines()[-1])
    assert report[0]["problems"] == [] and report[0]["files"] == 1 and report[0]["current_rows"] == 4


def test_user_errors_are_one_line_exit_2(tmp_path, capsys):
    assert main(["run", str(tmp_path / "nope.txt"), "-w", str(tmp_path / "w")]) == 2
    (tmp_path / "l.txt").write_text("# nothing\n")
    assert main(["run", str(tmp_path / "l.txt"), "-w", str(tmp_path / "w")]) == 2
    (tmp_path / "l.txt").write_text(str(tmp_path) + "\n")
    assert main(["run", str(tmp_path / "l.txt"), "--stage", "bogus"]) == 2
    assert main(["run", str(tmp_path / "l.txt"), "--set", "ingest.max_frames=many"]) == 2
    assert main(["run", str(tmp_path / "l.txt"), "--set", "ingest.nosuchkey=1"]) == 2
    assert main(["status", str(tmp_path / "empty")]) == 2
    assert main(["manifest", "query", str(tmp_path), "SELEC nonsense"]) == 2


def test_a_closed_stdout_pipe_ends_the_command_quietly(tmp_path):
    """``annotate ... | head`` style: the reader is gone before the command writes. No traceback, and the
    shell's status for SIGPIPE (141)."""
    import subprocess
    import sys

    cmd = f"{{ sleep 0.5; {sys.executable} -m annotate synth --list; }} | true; echo ${{PIPESTATUS[0]}}"
    done = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert done.stdout.strip() == "141", (done.stdout, done.stderr)
    assert "Traceback" not in done.stderr and "Exception ignored" not in done.stderr, done.stderr


def test_exit_status_is_zero_without_failures_and_the_workdir_is_an_option_everywhere(tmp_path, capsys):
    folders = [make_image_folder(tmp_path / "in" / f"c{i}", n=3, seed=i) for i in range(2)]
    lst = write_list(tmp_path / "videos.txt", [*folders, folders[0]])  # a duplicate line: a rejection
    wd = tmp_path / "w"
    assert _run_ingest(lst, wd) == 0
    assert capsys.readouterr().out.splitlines()[-1].startswith("  ingest       ok=2     rejected=1")
    for argv in (
        ["status", "-w", str(wd), "--json"],
        ["manifest", "show", "-w", str(wd), "ingest", "--json"],
        ["manifest", "stats", "--workdir", str(wd), "ingest", "--json"],
        ["manifest", "validate", "-w", str(wd), "ingest", "--json"],
        ["manifest", "query", "-w", str(wd), "SELECT count(*) AS n FROM ingest", "--json"],
    ):
        assert main(argv) == 0, argv
        assert capsys.readouterr().out.strip(), argv
    assert main(["manifest", "validate", "-w", str(wd)]) == 0 and "ingest:" in capsys.readouterr().out
    assert main(["status", str(wd), "-w", str(wd)]) == 2  # given twice
    assert main(["status"]) == 2


def test_progress_lines_when_stderr_is_not_a_terminal(tmp_path, capsys):
    folders = [make_image_folder(tmp_path / "in" / f"c{i}", n=3, seed=i) for i in range(3)]
    lst = write_list(tmp_path / "videos.txt", folders)
    args = ["run", str(lst), "-w", str(tmp_path / "w"), "-j", "0", "--stage", "ingest", "--set", "ingest.max_side=32"]
    assert main([*args, "--progress-interval", "0"]) == 0
    lines = [
        line.split("annotate.progress: ")[1] for line in capsys.readouterr().err.splitlines() if "progress" in line
    ]
    shape = re.compile(r"ingest: (\d)/3 done \(ok \1, rejected 0, failed 0\), [0-9.e+]+ clip/s, ETA (\?|<1s|\d+s)")
    assert lines and all(shape.fullmatch(line) for line in lines), lines
    assert {line.split("/")[0] for line in lines} >= {"ingest: 1", "ingest: 2"}
    assert lines[-1].startswith("ingest: 3/3 done") and lines[-1].endswith("ETA 0s")
    assert main([*args, "-w", str(tmp_path / "w2"), "--no-progress"]) == 0
    assert "annotate.progress" not in capsys.readouterr().err


def test_verbosity_flags_work_before_and_after_the_command(workdir):
    import logging

    _, wd = workdir
    root = logging.getLogger()
    handlers, level = root.handlers[:], root.level
    try:
        for argv, want in (
            (["status", str(wd), "-q"], logging.WARNING),
            (["-q", "status", str(wd)], logging.WARNING),
            (["status", "-w", str(wd), "-v"], logging.DEBUG),
            (["manifest", "show", str(wd), "ingest", "-q"], logging.WARNING),
            (["status", str(wd)], logging.INFO),
        ):
            assert main(argv) == 0, argv
            assert root.level == want, argv
    finally:
        root.handlers[:] = handlers
        root.setLevel(level)
