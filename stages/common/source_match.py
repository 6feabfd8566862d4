"""Match frames of two sequences by their source keys (file names or source frame indices).

Rule (the same one evaluation uses): a str key matches the reference str key with the same file stem
(``0001.jpg`` matches ``0001.png``); an int key matches the reference int key of the same value or, when the
reference keys are all file names, the reference frame at that position.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

SourceKey = str | int


def _stem(name: str) -> str:
    return Path(str(name)).stem


def match_source_keys(keys: Sequence[SourceKey], ref_keys: Sequence[SourceKey]) -> np.ndarray:
    """(len(keys),) int: for each key the index of its reference frame, -1 where none (first claim wins)."""
    by_int = {}
    by_stem = {}
    for r, k in enumerate(ref_keys):
        if isinstance(k, int) and not isinstance(k, bool):
            by_int.setdefault(k, r)
        else:
            by_stem.setdefault(_stem(str(k)), r)
    all_str = bool(ref_keys) and not by_int
    out = np.full(len(keys), -1, dtype=np.int64)
    used: set[int] = set()
    for q, k in enumerate(keys):
        if isinstance(k, bool):
            continue
        if isinstance(k, int):
            r = by_int.get(k, k if all_str and 0 <= k < len(ref_keys) else None)
        else:
            r = by_stem.get(_stem(k))
        if r is not None and r not in used:
            out[q] = r
            used.add(r)
    return out
