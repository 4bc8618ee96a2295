"""Ending the process without the interpreter's teardown after a command that leaves nothing to shut down.

After ``clean`` (one process, serial) freeing the model, the solver's arrays
and numba's compiled kernels one object at a time cost 0.3-0.6 s per run,
more than the bundle adjustment of a small model (docs/fast_solver.md,
"Start-up"). Such a command calls :func:`allow_fast_exit`; the entry point
then calls :func:`fast_exit`, which flushes stdout, stderr and the log and
ends the process with ``os._exit`` and the same status. Everything the
command writes is complete and renamed into place before it returns.
``COLMAP_LINF_FAST_EXIT=0`` switches it off.
"""

from __future__ import annotations

import os
import sys

from .errors import exit_status

_allowed = [False]  # set by a command that leaves nothing to shut down (clean, serial)


def allow_fast_exit(allowed: bool) -> None:
    """Whether the process may end without teardown once the command is over."""
    _allowed[0] = bool(allowed)


def fast_exit(code) -> None:
    """End the process now with the status ``sys.exit(code)`` would give, if the command allowed it.

    Returns (doing nothing) if it did not, or ``COLMAP_LINF_FAST_EXIT=0``.
    """
    if not _allowed[0] or os.environ.get("COLMAP_LINF_FAST_EXIT", "1") == "0":
        return
    import logging

    status = exit_status(code)
    logging.shutdown()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # a closed pipe: nothing more to say
            pass
    os._exit(status)
