"""Give freed heap memory back to the operating system between the stages of a large ``clean``.

Unpacking the model creates millions of short-lived Python objects and the
residual model and LP builders large numpy temporaries. glibc's allocator
keeps what they freed in its arenas (its mmap threshold rises after large
frees, so later mid-size arrays come from the heap as well), and that memory
counts in the process's resident size while the solver allocates its own: at
1M observations about 200 MB of the peak. ``malloc_trim(0)`` returns those
free pages (a few milliseconds). It changes no value. A no-op where the C
library has no ``malloc_trim`` (macOS, musl, Windows).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import sys

_trim = None
if sys.platform.startswith("linux"):
    try:
        _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6")
        _trim = getattr(_libc, "malloc_trim", None)
        if _trim is not None:
            _trim.argtypes = [ctypes.c_size_t]
            _trim.restype = ctypes.c_int
    except OSError:
        _trim = None


def release_freed_memory() -> bool:
    """``malloc_trim(0)`` where available; True if it ran."""
    if _trim is None:
        return False
    _trim(0)
    return True
