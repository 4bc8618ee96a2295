"""glibc's allocator between the stages of a large ``clean``: freed memory given back, mid-size arrays reused.

Unpacking the model creates millions of short-lived Python objects and the
residual model and LP builders large numpy temporaries. glibc's allocator
keeps what they freed in its arenas (arrays below its mmap threshold come
from the heap), and that memory counts in the process's resident size while
the solver allocates its own: at 1M observations about 200 MB of the peak.
``malloc_trim(0)`` (:func:`release_freed_memory`) returns those free pages (a
few milliseconds). The command line also fixes the allocator's thresholds
once (:func:`reuse_freed_memory`; by default glibc moves them after large
frees), so that the solver's mid-size arrays are reused from the heap between
its factorizations and LPs instead of being mapped afresh each time. Neither
changes a value; both are no-ops where the C library lacks the function
(macOS, musl, Windows).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import sys

_trim = _mallopt = None
if sys.platform.startswith("linux"):
    try:
        _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        _trim = getattr(_libc, "malloc_trim", None)
        if _trim is not None:
            _trim.argtypes = [ctypes.c_size_t]
            _trim.restype = ctypes.c_int
        _mallopt = getattr(_libc, "mallopt", None)
        if _mallopt is not None:
            _mallopt.argtypes = [ctypes.c_int, ctypes.c_int]
            _mallopt.restype = ctypes.c_int
    except OSError:
        _trim = _mallopt = None

M_TRIM_THRESHOLD, M_MMAP_THRESHOLD = -1, -3  # glibc's mallopt parameters (malloc.h)
REUSE_MMAP_THRESHOLD = 32 << 20  # arrays below this come from the heap (glibc's own upper bound for its dynamic value)
REUSE_TRIM_THRESHOLD = 64 << 20  # free memory at the heap's top kept up to this (malloc_trim still returns it)


def release_freed_memory() -> bool:
    """``malloc_trim(0)`` where available; True if it ran."""
    if _trim is None:
        return False
    _trim(0)
    return True


def reuse_freed_memory() -> bool:
    """Fix glibc's mmap threshold at 32 MiB and its trim threshold at 64 MiB (``mallopt``), for the process;
    True if it ran (a no-op where the C library has no ``mallopt``, and when ``MALLOC_MMAP_THRESHOLD_``,
    ``MALLOC_TRIM_THRESHOLD_`` or a ``glibc.malloc`` tunable in ``GLIBC_TUNABLES`` is set: the user's settings stay).

    glibc raises its mmap threshold after each large free (up to 32 MiB) and returns the heap's free top to
    the system above twice that. The solver's per-factorization arrays (a few MB each at 45k observations)
    then moved between mmap and a heap that was trimmed between the L-inf levels' LPs, so each LP paid fresh
    pages again: on the 45k scene's ``dk`` 54,000 minor page faults in its solves, 10,600 with the thresholds
    fixed (``linf``: 52,600 and 2,500-2,700; results/fast_solver/2026-12-22-session13-layout.md). The command line
    calls it once (:func:`colmap_linf.cli.main`); :func:`release_freed_memory` still returns freed memory
    between the stages. It changes no value."""
    if _mallopt is None or any(k in os.environ for k in ("MALLOC_MMAP_THRESHOLD_", "MALLOC_TRIM_THRESHOLD_")) \
            or "glibc.malloc." in os.environ.get("GLIBC_TUNABLES", ""):
        return False  # (the user's own settings stay)
    ok = _mallopt(M_MMAP_THRESHOLD, REUSE_MMAP_THRESHOLD) == 1
    return bool(_mallopt(M_TRIM_THRESHOLD, REUSE_TRIM_THRESHOLD) == 1 and ok)
