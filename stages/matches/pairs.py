"""Pair selection: a sequential window plus loop-closure candidates from a global image descriptor for
ordered (video) frames, exhaustive pairs for small unordered sets.

The global descriptor is a VLAD of the clip's own RootSIFT descriptors over a small k-means vocabulary built
from them, so retrieval needs no trained weights. Cost is O(N * (window + loop_k)) pairs: linear in frames.
"""

from __future__ import annotations

from collections.abc import Sequence

import cv2
import numpy as np

from stages.matches.features import Pair


def exhaustive_pairs(n: int) -> list[Pair]:
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def sequential_pairs(n: int, window: int) -> list[Pair]:
    return [(i, j) for i in range(n) for j in range(i + 1, min(n, i + 1 + window))]


def vlad(descriptors: Sequence[np.ndarray], n_words: int = 32, sample: int = 20000, seed: int = 0) -> np.ndarray:
    """(N, n_words * D) L2-normalised, power-normalised VLAD per frame from per-frame (K_f, D) descriptors."""
    rng = np.random.default_rng(seed)
    nonempty = [d for d in descriptors if len(d)]
    if not nonempty:
        return np.zeros((len(descriptors), 1), np.float32)
    pool = np.concatenate(nonempty).astype(np.float32)
    if len(pool) > sample:
        pool = pool[rng.choice(len(pool), sample, replace=False)]
    k = int(min(n_words, max(1, len(pool) // 10)))
    cv2.setRNGSeed(seed)
    criteria = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_MAX_ITER, 20, 1e-3)
    _, _, centres = cv2.kmeans(pool, k, None, criteria, 1, cv2.KMEANS_PP_CENTERS)
    out = np.zeros((len(descriptors), k * pool.shape[1]), np.float32)
    for f, d in enumerate(descriptors):
        if not len(d):
            continue
        words = np.argmax(d @ centres.T - 0.5 * (centres**2).sum(1), axis=1)
        v = np.zeros_like(centres)
        np.add.at(v, words, d - centres[words])
        v = np.sign(v) * np.sqrt(np.abs(v))
        out[f] = v.ravel() / max(float(np.linalg.norm(v)), 1e-12)
    return out


def retrieval_pairs(global_desc: np.ndarray, top_k: int, min_gap: int, min_similarity: float) -> list[Pair]:
    """For each frame its ``top_k`` most similar frames at least ``min_gap`` apart in order, above
    ``min_similarity`` (cosine)."""
    n = len(global_desc)
    if n < 2 or top_k <= 0:
        return []
    sim = global_desc @ global_desc.T
    idx = np.arange(n)
    sim[np.abs(idx[:, None] - idx[None, :]) < max(min_gap, 1)] = -np.inf
    out: set[Pair] = set()
    for i in range(n):
        cand = np.argsort(-sim[i])[:top_k]
        for j in cand:
            if np.isfinite(sim[i, j]) and sim[i, j] >= min_similarity:
                out.add((min(i, int(j)), max(i, int(j))))
    return sorted(out)


def select_pairs(
    n: int,
    ordered: bool,
    *,
    window: int,
    exhaustive_max: int,
    global_desc: np.ndarray | None,
    loop_k: int,
    loop_min_similarity: float,
) -> tuple[list[Pair], str]:
    """The pairs to match and the strategy name: "exhaustive" for unordered frames or at most ``exhaustive_max``
    of them (pass 0 to never), else "sequential+retrieval"."""
    if not ordered or n <= exhaustive_max:
        return exhaustive_pairs(n), "exhaustive"
    pairs = set(sequential_pairs(n, window))
    if global_desc is not None:
        pairs.update(retrieval_pairs(global_desc, loop_k, window + 1, loop_min_similarity))
    return sorted(pairs), "sequential+retrieval"
