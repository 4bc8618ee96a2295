"""The package logger and a guard that hides COLMAP's own log output."""

from __future__ import annotations

import contextlib
import logging
import os
import sys
import tempfile

logger = logging.getLogger("colmap_linf")


def configure(verbosity: int = 0) -> None:
    """Set up console logging: -1 quiet (errors only), 0 info, 1 debug."""
    level = {-1: logging.ERROR, 0: logging.INFO}.get(verbosity, logging.DEBUG)
    logger.setLevel(level)
    if not any(getattr(h, "_colmap_linf", False) for h in logger.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("[colmap-linf] %(message)s"))
        handler._colmap_linf = True  # type: ignore[attr-defined]
        logger.addHandler(handler)
    logger.propagate = False


@contextlib.contextmanager
def capture_native_output(enabled: bool = True):
    """Redirect the C/C++ stdout and stderr (glog, Ceres) to a temp file.

    COLMAP logs through glog straight to file descriptor 2, which Python's
    ``sys.stderr`` redirection cannot catch. Unless ``enabled`` is false
    (``--verbose``), the file descriptors 1 and 2 are pointed at a temporary
    file for the duration of the block; its text is logged at debug level.
    """
    if not enabled:
        yield
        return
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    with tempfile.TemporaryFile(mode="w+b") as sink:
        try:
            os.dup2(sink.fileno(), 1)
            os.dup2(sink.fileno(), 2)
            yield
        finally:
            sys.stdout.flush()
            sys.stderr.flush()
            os.dup2(saved[0], 1)
            os.dup2(saved[1], 2)
            os.close(saved[0])
            os.close(saved[1])
            sink.seek(0)
            text = sink.read().decode("utf-8", "replace").strip()
            if text:
                logger.debug("COLMAP output:\n%s", text)
