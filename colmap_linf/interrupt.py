"""SIGINT / SIGTERM during a clean: exit at once, non-zero, with nothing written.

Python runs signal handlers only between bytecodes of the main thread, and a
solver call (Clarabel, HiGHS) can take minutes in native code. So the CLI runs
the work in a worker thread (:func:`run_interruptible`); both solvers release
the GIL, so the main thread stays free to handle a signal the moment it comes.

On a signal the main thread first closes the *commit gate*: an output folder
becomes visible only through :func:`commit` (the final rename of a finished
temporary folder), and no commit can start once the gate is closed. It then
waits briefly for a temporary folder being written to be given up, deletes any
that is left, prints one line and leaves with ``os._exit`` (128 + signal
number), without waiting for the solver.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from .errors import ColmapLinfError


class Interrupted(ColmapLinfError):
    """A signal asked us to stop; nothing was committed."""


_gate = threading.Lock()
_state = {"signal": None, "committed": []}
_pending: set[Path] = set()


def requested() -> int | None:
    """The signal number that asked us to stop, or None."""
    return _state["signal"]


def check() -> None:
    """Raise :class:`Interrupted` if a stop was requested."""
    if _state["signal"] is not None:
        raise Interrupted(f"interrupted by {signal.Signals(_state['signal']).name}: nothing was written")


@contextmanager
def pending_output(path: Path):
    """Register a temporary output folder, deleted if we are stopped while it exists."""
    _pending.add(Path(path))
    try:
        yield
    finally:
        _pending.discard(Path(path))


def commit(action, target) -> None:
    """Run ``action`` (the rename that makes ``target`` visible) unless a stop was requested."""
    with _gate:
        check()
        action()
        _state["committed"].append(Path(target))


def _stop(signum: int, message_out) -> None:
    with _gate:  # waits for a rename in progress; none can start afterwards
        _state["signal"] = signum
    deadline = time.monotonic() + 30.0
    while _pending and time.monotonic() < deadline:  # a writer gives its folder up at the gate
        time.sleep(0.02)
    for p in list(_pending):
        shutil.rmtree(p, ignore_errors=True)
    name = signal.Signals(signum).name
    if _state["committed"]:
        message_out(f"Error: interrupted by {name} after {', '.join(map(str, _state['committed']))} was written")
    else:
        message_out(f"Error: interrupted by {name}: nothing was written")
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(128 + signum)


def run_interruptible(fn, *args, message_out=None, **kwargs):
    """Call ``fn(*args, **kwargs)`` in a worker thread; SIGINT/SIGTERM stop the process cleanly.

    Returns what ``fn`` returns and re-raises what it raises. Outside the main
    thread (where signals cannot be handled) ``fn`` is simply called.
    """
    if threading.current_thread() is not threading.main_thread():
        return fn(*args, **kwargs)
    from .colmap_io import load_native

    load_native()  # pycolmap (glog) replaces the SIGTERM handler when first imported: import it before ours
    out = message_out or (lambda line: print(line, file=sys.stderr))
    box: dict = {}

    def work():
        try:
            box["value"] = fn(*args, **kwargs)
        except BaseException as exc:  # handed to the main thread
            box["error"] = exc

    received: list[int] = []
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    for s in previous:
        signal.signal(s, lambda signum, frame: received.append(signum))
    try:
        worker = threading.Thread(target=work, name="colmap-linf-worker", daemon=True)
        worker.start()
        while worker.is_alive():
            worker.join(0.05)
            if received:
                _stop(received[0], out)
        if received:
            _stop(received[0], out)
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    if "error" in box:
        raise box["error"]
    return box["value"]
