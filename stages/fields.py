"""The settings of a stage config, for people: each field's name, type, default and doc.

A field's doc is where the config declares it: ``#:`` comments on the field's own lines, ``#:`` lines
right after them (a continuation), ``#:`` lines right before a field that has none of its own (Sphinx's
convention), or a string literal right after the field. A field whose type is itself a
:class:`~stages.base.StageConfig` is listed field by field under ``<field>.<name>``; one whose type is a
:class:`~stages.base.ConfigGroup`, setting by setting under their flat names.
"""

from __future__ import annotations

import ast
import dataclasses
import functools
import inspect
import io
import textwrap
import tokenize
import types
import typing
from dataclasses import dataclass
from typing import Any

from stages.base import ConfigGroup, StageConfig


@dataclass(frozen=True)
class FieldDoc:
    """One setting: its dotted ``name`` within the stage, its type as written for people, its default
    (plain data: tuples as lists) and its doc (one line, empty when the config has none). A group's
    setting goes by its flat name, and ``group_name`` is ``<group>.<field>`` ("" for any other)."""

    name: str
    type: str
    default: Any
    doc: str
    group_name: str = ""


def type_name(tp: Any) -> str:
    """``float | None``, ``"a" | "b"`` for a Literal, ``tuple[int, ...]``, ``str``."""
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Literal:
        return " | ".join(f'"{a}"' if isinstance(a, str) else repr(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " | ".join("None" if a is type(None) else type_name(a) for a in args)
    if origin is tuple:
        inner = ", ".join("..." if a is Ellipsis else type_name(a) for a in args)
        return f"tuple[{inner}]"
    return getattr(tp, "__name__", str(tp))


def field_docs(config_cls: type[StageConfig] | type[ConfigGroup], prefix: str = "", group: str = "") -> list[FieldDoc]:
    """Every setting of ``config_cls`` in declaration order (``group``: the field holding ``config_cls``, a
    :class:`~stages.base.ConfigGroup`)."""
    hints = typing.get_type_hints(config_cls)
    docs = _docs_in_source(config_cls)
    out: list[FieldDoc] = []
    for f in dataclasses.fields(config_cls):
        tp = hints[f.name]
        if isinstance(tp, type) and issubclass(tp, StageConfig):
            out.extend(field_docs(tp, f"{prefix}{f.name}."))
            continue
        if isinstance(tp, type) and issubclass(tp, ConfigGroup):
            out.extend(field_docs(tp, prefix, f"{prefix}{f.name}"))
            continue
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        plain = list(default) if isinstance(default, tuple) else default
        name = f"{prefix}{f.metadata.get('flat', f.name)}"
        out.append(FieldDoc(name, type_name(tp), plain, docs.get(f.name, ""), f"{group}.{f.name}" if group else ""))
    return out


def _join(parts: list[str]) -> str:
    return " ".join(" ".join(p.split()) for p in parts if p.strip())


@functools.cache
def _docs_in_source(config_cls: type) -> dict[str, str]:
    """Field name -> doc, from the class body and those of its StageConfig (or ConfigGroup) bases (a
    subclass's own win)."""
    docs: dict[str, str] = {}
    bases = (StageConfig, ConfigGroup)
    for cls in reversed(config_cls.__mro__):
        if cls is object or not (isinstance(cls, type) and issubclass(cls, bases)) or cls in bases:
            continue
        docs.update(_class_docs(cls))
    return docs


def _class_docs(cls: type) -> dict[str, str]:
    try:
        source = textwrap.dedent(inspect.getsource(cls))
    except (OSError, TypeError):  # defined where there is no source (an interactive session)
        return {}
    body = next(n for n in ast.parse(source).body if isinstance(n, ast.ClassDef)).body
    comments: dict[int, tuple[str, bool]] = {}  # line -> (text after "#:", whether the line holds only it)
    lines = source.splitlines()
    for tok in tokenize.generate_tokens(io.StringIO(source).readline):
        if tok.type == tokenize.COMMENT and tok.string.startswith("#:"):
            row = tok.start[0]
            comments[row] = (tok.string[2:].strip(), lines[row - 1].lstrip().startswith("#:"))
    fields = [(i, n) for i, n in enumerate(body) if isinstance(n, ast.AnnAssign) and isinstance(n.target, ast.Name)]
    docs: dict[str, str] = {}
    claimed: set[int] = set()
    own: dict[str, list[str]] = {}
    for _, node in fields:
        rows = range(node.lineno, (node.end_lineno or node.lineno) + 1)
        own[node.target.id] = [comments[r][0] for r in rows if r in comments]  # type: ignore[union-attr]
    for k, (i, node) in enumerate(fields):
        name = node.target.id  # type: ignore[union-attr]
        parts = list(own[name])
        end = node.end_lineno or node.lineno
        nxt = fields[k + 1][1] if k + 1 < len(fields) else None
        if parts and (nxt is None or own[nxt.target.id]):  # type: ignore[union-attr]
            row = end + 1
            while row in comments and comments[row][1]:  # continuation lines
                parts.append(comments[row][0])
                claimed.add(row)
                row += 1
        if not parts:
            row = node.lineno - 1
            before = []
            while row in comments and comments[row][1] and row not in claimed:
                before.insert(0, comments[row][0])
                row -= 1
            parts = before
        if i + 1 < len(body):
            after = body[i + 1]
            if (
                isinstance(after, ast.Expr)
                and isinstance(after.value, ast.Constant)
                and isinstance(after.value.value, str)
            ):
                parts.append(after.value.value)
        docs[name] = _join(parts)
    return docs
