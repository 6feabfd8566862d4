"""Repository hygiene: the README stays a user's first document, module docstrings stay short, code and
documents carry no history markers, and every stage setting's doc attaches to its own field.

History belongs in ``git log``; documents and comments say what is and why. The markers below are precise
patterns (a numbered session, an issue number, "(was X)", "was ... now", a stage version used as a date),
with examples that must and must not match, so that the check flags history and not ordinary prose.
"""

from __future__ import annotations

import ast
import io
import os
import re
import subprocess
import tokenize
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

#: the README is a user's first five minutes; longer material lives in docs/
README_MAX_LINES = 300
#: a module docstring says what the module does and its conventions in a few lines
MODULE_DOCSTRING_MAX_LINES = 15
#: lines of a function in stages/, ``def`` to its last line; a longer one is several steps without names
FUNCTION_MAX_LINES = 80
DOCSTRING_PACKAGES = ("annotate", "stages", "classifiers", "manifests", "benchmarks", "tests")
HISTORY_SUFFIXES = (".py", ".md", ".toml")
CONFIG_BASES = ("StageConfig", "ConfigGroup")
#: directories a checkout may hold that are not the project's files (when git cannot list them)
SKIP_DIRS = {".git", ".venv", "venv", "sample", "__pycache__", ".pytest_cache", ".ruff_cache", "build", "dist"}

HISTORY_MARKERS = {
    "numbered session": r"\bsessions?[ -]\d+",
    "relative session": r"\b(?:this|that|last|previous|next|earlier) session\b",
    "issue number": r"\bissues?[ -]#?\d+\b",
    "#N reference": r"(?:^|[\s(\[])#\d{1,5}(?=[\s).,:\]]|$)",
    "(was X)": r"\(was\b",
    "was ... now": r"\bwas\b(?:[^.;\n]|\.(?=\d)){0,60}\bnow\b",
    "stage version as a date": (
        r"\b(?:sfm|matches|ingest|prefilter|masks|mvs|consistency|quality|export|generator) version \d+"
    ),
    "since / until a version": r"\b(?:since|until|before|after) (?:\w+ )?version \d+",
    "used to be": r"\bused to be\b",
    "before / after the fix": r"\b(?:before|after) the fix\b",
}
_MARKERS = {name: re.compile(rx, re.IGNORECASE) for name, rx in HISTORY_MARKERS.items()}

HISTORY_EXAMPLES = (
    "Focal errors measured in session 13",
    "Sessions 4-8 rejected it in sfm",
    "issue 4's bar is AUC@3 >= 80",
    "wrong but fully registered models (colmap/glomap #145), which",
    "max_cost = 0.08 (was 0.3)",
    "fox was 99.2 and is now 99.5",
    "Before sfm version 8 it gave 70.0",
    "on generator version 2 renders",
    "since version 3 the stage reads it",
    "the global model used to be rejected",
    "with the old options put back, as before the fix",
)
PROSE_EXAMPLES = (
    'stroke="#999"/>',
    "section{border-top:2px solid #888;padding:.5em 0}",
    ".ok{color:#070}textarea{width:40em}",
    "version = 3",
    "a record of schema version 1",
    '@pytest.fixture(scope="session")',
    "start_new_session=True",
    "fixed camera zooming in (horizontal FoV 70 -> 30 deg)",
    "a frame that was registered keeps its pose",
    "the client issues a request per clip",
    "#: pixels, 1.5 px of Sampson distance",
    "now that every frame has its own camera, the checks hold for each",
)


def history_markers(text: str) -> list[str]:
    """Names of the history markers found in ``text``."""
    return [name for name, rx in _MARKERS.items() if rx.search(text)]


def project_files() -> list[Path]:
    """The project's files: what git tracks or would track (ignored files left out); a walk of the tree
    without the usual build and environment folders where git is not available."""
    try:
        out = subprocess.run(
            ["git", "ls-files", "--cached", "--others", "--exclude-standard", "-z"],
            cwd=ROOT,
            capture_output=True,
            check=True,
            timeout=60,
        ).stdout.decode()
        return sorted(ROOT / p for p in out.split("\0") if p and (ROOT / p).is_file())
    except (OSError, subprocess.SubprocessError):
        files = []
        for dirpath, dirnames, filenames in os.walk(ROOT):
            dirnames[:] = [d for d in dirnames if d not in SKIP_DIRS and not d.startswith(".")]
            files.extend(Path(dirpath) / f for f in filenames)
        return sorted(files)


def module_docstring_lines(path: Path) -> int:
    doc = ast.get_docstring(ast.parse(path.read_text(encoding="utf-8")))
    return 0 if doc is None else len(doc.strip().splitlines())


def config_field_doc_problems(path: Path, root: Path = ROOT) -> list[str]:
    """Fields of the ``StageConfig`` and ``ConfigGroup`` subclasses in ``path`` whose doc Sphinx would not
    attach to them.

    Sphinx takes a field's doc from a ``#:`` comment after the whole assignment on its last line, or else
    from the block of ``#:`` lines right above it. A ``#:`` comment inside a parenthesised value is lost,
    and ``#:`` lines under a field with a same-line doc attach to the next field instead."""
    source = path.read_text(encoding="utf-8")
    if "StageConfig" not in source and "ConfigGroup" not in source:
        return []
    lines = source.splitlines()
    doc_comments: dict[int, list[bool]] = {}  # line -> per #: comment, whether it sits inside brackets
    depth = 0
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.OP and tok.string in "([{":
            depth += 1
        elif tok.type == tokenize.OP and tok.string in ")]}":
            depth -= 1
        elif tok.type == tokenize.COMMENT and tok.string.startswith("#:"):
            doc_comments.setdefault(tok.start[0], []).append(depth > 0)
    problems = []
    for cls in ast.walk(ast.parse(source)):
        if not isinstance(cls, ast.ClassDef) or not any(getattr(b, "id", "") in CONFIG_BASES for b in cls.bases):
            continue
        for stmt in cls.body:
            if not (isinstance(stmt, ast.AnnAssign) and isinstance(stmt.target, ast.Name)):
                continue
            where = f"{path.relative_to(root)}:{stmt.lineno} {cls.name}.{stmt.target.id}"
            inside = [c for line in range(stmt.lineno, stmt.end_lineno + 1) for c in doc_comments.get(line, []) if c]
            same_line = any(not c for c in doc_comments.get(stmt.end_lineno, []))
            above = stmt.lineno >= 2 and lines[stmt.lineno - 2].lstrip().startswith("#:")
            if inside:
                problems.append(f"{where}: a #: doc inside the parenthesised value")
            elif same_line and above:
                problems.append(f"{where}: #: lines above a field that has a same-line doc")
            elif not same_line and not above:
                problems.append(f"{where}: no #: doc")
    return problems


def test_readme_is_a_short_users_document():
    n = len((ROOT / "README.md").read_text(encoding="utf-8").splitlines())
    assert n <= README_MAX_LINES, f"README.md has {n} lines; move material into docs/"


def test_no_module_docstring_is_longer_than_a_few_lines():
    long = [
        f"{p.relative_to(ROOT)}: {n} lines"
        for p in project_files()
        if p.suffix == ".py" and p.relative_to(ROOT).parts[0] in DOCSTRING_PACKAGES
        for n in [module_docstring_lines(p)]
        if n > MODULE_DOCSTRING_MAX_LINES
    ]
    assert not long, "module docstrings over 15 lines:\n" + "\n".join(long)


@pytest.mark.parametrize("text", HISTORY_EXAMPLES)
def test_history_markers_are_recognised(text):
    assert history_markers(text), text


@pytest.mark.parametrize("text", PROSE_EXAMPLES)
def test_ordinary_prose_is_not_a_history_marker(text):
    assert history_markers(text) == [], text


def test_no_history_markers_in_code_or_documents():
    here = Path(__file__).resolve()
    found = []
    for path in project_files():
        if path.suffix not in HISTORY_SUFFIXES or path.resolve() == here:
            continue
        for k, line in enumerate(path.read_text(encoding="utf-8", errors="replace").splitlines(), 1):
            for name in history_markers(line):
                found.append(f"{path.relative_to(ROOT)}:{k}: [{name}] {line.strip()[:100]}")
    assert not found, "history belongs in git log:\n" + "\n".join(found)


def test_every_stage_setting_has_its_own_doc():
    stages_dir = ROOT / "stages"
    problems = [
        q
        for p in project_files()
        if p.suffix == ".py" and stages_dir in p.parents
        for q in config_field_doc_problems(p)
    ]
    assert not problems, "\n".join(problems)


def long_functions(path: Path, root: Path = ROOT, max_lines: int = FUNCTION_MAX_LINES) -> list[str]:
    """The functions and methods in ``path`` longer than ``max_lines``, ``def`` line to last line."""
    return [
        f"{path.relative_to(root)}:{node.lineno} {node.name}: {n} lines"
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8")))
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        for n in [node.end_lineno - node.lineno + 1]
        if n > max_lines
    ]


def test_no_function_in_stages_is_longer_than_a_screen():
    stages_dir = ROOT / "stages"
    long = [q for p in project_files() if p.suffix == ".py" and stages_dir in p.parents for q in long_functions(p)]
    assert not long, f"functions over {FUNCTION_MAX_LINES} lines (split them into named steps):\n" + "\n".join(long)


def test_the_function_length_check_counts_from_def_to_the_last_line(tmp_path):
    path = tmp_path / "example.py"
    path.write_text(
        "@decorator\n"
        "def five():\n"
        "    a = 1\n"
        "\n"
        "    b = 2\n"
        "    return a + b\n"
        "\n"
        "\n"
        "class C:\n"
        "    async def three(self):\n"
        "        a = 1\n"
        "        return a\n"
    )
    assert long_functions(path, root=tmp_path, max_lines=2) == [
        "example.py:2 five: 5 lines",
        "example.py:10 three: 3 lines",
    ]
    assert long_functions(path, root=tmp_path, max_lines=4) == ["example.py:2 five: 5 lines"]
    assert long_functions(path, root=tmp_path, max_lines=5) == []


def test_the_field_doc_check_finds_misattached_docs(tmp_path):
    """The three ways a field doc goes astray, and the two right ones."""
    path = tmp_path / "example.py"
    path.write_text(
        "class Config(StageConfig):\n"
        "    inside: str = (\n"
        '        "auto"  #: lost: inside the brackets\n'
        "    )\n"
        "    first: int = 1  #: a same-line doc\n"
        "    #: continuation of first's doc, which Sphinx gives to second\n"
        "    second: int = 2  #: second's own doc\n"
        "    bare: int = 3\n"
        "    #: a block above its field\n"
        "    right: int = 4\n"
        "    also_right: int = 5  #: a same-line doc\n"
    )
    problems = config_field_doc_problems(path, root=tmp_path)
    assert [p.split(" ", 1)[1].split(":")[0] for p in problems] == ["Config.inside", "Config.second", "Config.bare"]
