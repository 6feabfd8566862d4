"""Pixel chunks of a PatchMatch cost evaluation on a thread pool, so that one frame keeps several cores busy.

Each chunk is computed whole by one thread, with the same operations in the same order whatever the number
of threads: on one torch intra-op thread (``torch.set_num_threads(1)``) the costs are bit-identical for any
``workers``. PyTorch releases the GIL inside its operators, so the threads overlap but for the Python
between operators.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor


@functools.cache
def _pool(workers: int) -> ThreadPoolExecutor:
    # one pool per size, kept for the life of the process: a clip evaluates the cost thousands of times
    return ThreadPoolExecutor(workers, thread_name_prefix=f"mvs-chunks-{workers}")


def run_chunks(fn: Callable[[int], None], starts: Sequence[int], workers: int) -> None:
    """``fn(s)`` for every chunk start in ``starts``, on ``workers`` threads (1: in this thread); ``fn``
    writes its own disjoint slice of the output. Returns when all are done; the first error is raised."""
    if workers <= 1 or len(starts) <= 1:
        for s in starts:
            fn(s)
        return
    futures = [_pool(workers).submit(fn, s) for s in starts]
    for f in futures:
        f.result()
