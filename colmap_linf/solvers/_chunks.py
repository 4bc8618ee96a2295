"""The observation passes of the ``fast`` kernels, split into chunks that run on threads.

The kernels release the GIL (the compiled ones around their loops, numba's with ``nogil=True``), so one pass over the
observations can run as a few chunks on Python threads, each over its own
range of observations. The split depends on the LP only (its number of
observations and where its points start), never on the machine or the number
of threads: every chunk sums into its own buffer and the buffers are combined
in chunk order, so a solve gives the same bits on 1, 2 or 8 threads
(``tests/test_fast_solver.py::test_kernel_threads_give_the_same_bits``).

Chunks end at point boundaries (the internal order is by point, then frame),
so the point and (point, frame) blocks of the normal matrix are each written
by one chunk only; the frame blocks and the theta-sized sums are per chunk.

``COLMAP_LINF_FAST_THREADS`` caps the threads (default: the CPUs this process
may run on, at most :data:`MAX_CHUNKS`; inside a Dask worker 1, since the
workers already share out the cores); 1 runs the chunks one after the other on
the calling thread. A value that is not a positive integer is ignored (with one
warning).
"""

from __future__ import annotations

import itertools
import os
import sys
import threading
from concurrent.futures import ThreadPoolExecutor, wait

import numpy as np

from ..log import logger

CHUNK_OBSERVATIONS = 4096  # observations per chunk at least: a smaller LP is one chunk (no thread hand-off)
MAX_CHUNKS = 8  # chunks per pass at most

_POOL: list = []  # [ThreadPoolExecutor] once created
_POOL_LOCK = threading.Lock()


def chunk_bounds(point: np.ndarray) -> np.ndarray:
    """(K + 1,) offsets of K chunks of the observations, each ending where a point's observations end.

    ``point`` is each observation's point index, non-decreasing. K = N // CHUNK_OBSERVATIONS, between 1 and
    MAX_CHUNKS; fewer when one point's observations span a cut.
    """
    n = len(point)
    k = int(min(MAX_CHUNKS, max(1, n // CHUNK_OBSERVATIONS)))
    cuts = np.searchsorted(point, point[(np.arange(1, k) * n) // k]) if k > 1 else np.zeros(0, np.int64)
    return np.unique(np.concatenate([[0], cuts, [n]]).astype(np.int64))


_WARNED: list = []  # the bad COLMAP_LINF_FAST_THREADS values already warned about


def _in_dask_worker() -> bool:
    mod = sys.modules.get("distributed")
    if mod is None:
        return False
    try:
        mod.get_worker()
    except ValueError:
        return False
    return True


def kernel_threads() -> int:
    """Threads for one pass: ``COLMAP_LINF_FAST_THREADS``, else 1 in a Dask worker, else the CPUs available;
    at most MAX_CHUNKS."""
    env = os.environ.get("COLMAP_LINF_FAST_THREADS", "").strip()
    if env:
        if env.isdigit() and int(env) > 0:
            return min(int(env), MAX_CHUNKS)
        if env not in _WARNED:
            _WARNED.append(env)
            logger.warning("COLMAP_LINF_FAST_THREADS=%r is not a positive integer: ignored", env)
    if _in_dask_worker():
        return 1
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    return max(1, min(int(n), MAX_CHUNKS))


def _pool() -> ThreadPoolExecutor:
    """The process's worker threads: created once with MAX_CHUNKS - 1 threads (idle threads cost nothing;
    never replaced, so no caller can be handed a pool that is shut down)."""
    with _POOL_LOCK:
        if not _POOL:
            _POOL.append(ThreadPoolExecutor(max_workers=MAX_CHUNKS - 1, thread_name_prefix="colmap-linf-fast"))
        return _POOL[0]


def each_chunk(bounds: np.ndarray, call) -> None:
    """``call(c, lo, hi)`` for every chunk c = 0..K-1 of ``bounds``; the chunks on up to :func:`kernel_threads`
    threads, the calling thread one of them (the workers take chunks from a shared counter, so a busy
    worker never holds a chunk back)."""
    k = len(bounds) - 1
    threads = min(k, kernel_threads())
    if threads <= 1:
        for c in range(k):
            call(c, int(bounds[c]), int(bounds[c + 1]))
        return
    counter = itertools.count()

    def work():
        while (c := next(counter)) < k:
            call(c, int(bounds[c]), int(bounds[c + 1]))

    pool = _pool()
    futures = [pool.submit(work) for _ in range(threads - 1)]
    try:
        work()
    finally:
        wait(futures)  # no chunk still running when this returns or raises
    for f in futures:
        f.result()
