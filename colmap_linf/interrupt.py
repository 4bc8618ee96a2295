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

The line says exactly what exists: a command first announces its outputs
with :func:`plan` (label and path); an output counts as written if it was
committed here, or if it exists now and is not what was there when it was
announced (a Dask worker in another process commits its own outputs). So
after the model is committed, a signal during the report, the plots or the
PLY files prints e.g. ``interrupted by SIGINT: the cleaned model was written
to OUT; the report (r.json) was not written``.
"""

from __future__ import annotations

import os
import shutil
import signal
import sys
import tempfile
import threading
import time
from contextlib import contextmanager
from pathlib import Path

from .errors import ColmapLinfError


class Interrupted(ColmapLinfError):
    """A signal asked us to stop; nothing was committed."""


_gate = threading.Lock()
_state = {"signal": None, "committed": [], "planned": [], "writers": 0}
_pending: set[Path] = set()


def _stamp(path: Path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_ino, st.st_mtime_ns


def plan(label: str, path) -> None:
    """Announce an output of this run (``label`` e.g. "the report"), for the message on a signal."""
    _state["planned"].append((label, Path(path), _stamp(Path(path))))


def reset() -> None:
    """Forget the outputs planned and committed by an earlier run in this process."""
    _state["planned"].clear()
    _state["committed"].clear()


def requested() -> int | None:
    """The signal number that asked us to stop, or None."""
    return _state["signal"]


def check() -> None:
    """Raise :class:`Interrupted` if a stop was requested."""
    if _state["signal"] is not None:
        raise Interrupted(f"interrupted by {signal.Signals(_state['signal']).name}: nothing was written")


@contextmanager
def writing():
    """Around the creation, writing and commit of one temporary output: none can start after a signal.

    A signal waits (up to 30 s) for the writers in progress to give their temporary outputs up, so
    nothing is left behind even when a temporary folder was created an instant before the signal.
    """
    with _gate:
        check()
        _state["writers"] += 1
    try:
        yield
    finally:
        with _gate:
            _state["writers"] -= 1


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
    while (_pending or _state["writers"]) and time.monotonic() < deadline:  # writers give up at the gate
        time.sleep(0.02)
    for p in list(_pending):
        if p.is_dir():
            shutil.rmtree(p, ignore_errors=True)
        else:
            p.unlink(missing_ok=True)
    message_out(f"Error: interrupted by {signal.Signals(signum).name}: {outputs_summary()}")
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(128 + signum)


def _written(path: Path, stamp) -> bool:
    if any(path == c for c in _state["committed"]):
        return True
    now = _stamp(path)
    return now is not None and now != stamp


def outputs_summary() -> str:
    """What was written and what was not, e.g. "the cleaned model was written to OUT; the report (r.json) was
    not written", or "nothing was written"."""
    planned = _state["planned"]
    written = [(label, p) for label, p, stamp in planned if _written(p, stamp)]
    missing = [(label, p) for label, p, stamp in planned if not _written(p, stamp)]
    extra = [c for c in _state["committed"] if all(c != p for _, p, _ in planned)]
    done = [f"{label} was written to {p}" for label, p in written] + [f"{c} was written" for c in extra]
    if not done:
        return "nothing was written"
    out = "; ".join(done)
    if missing:
        names = [f"{label} ({p})" for label, p in missing]
        verb = "was" if len(names) == 1 else "were"
        out += "; " + (", ".join(names[:-1]) + " and " + names[-1] if len(names) > 1 else names[0]) + \
            f" {verb} not written"
    return out


def write_text_atomic(path, text: str) -> None:
    """Write a file completely or not at all (a temporary sibling renamed into place through :func:`commit`)."""
    target = Path(path)
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = target.with_name(f".{target.name}.tmp-{os.getpid()}-{threading.get_ident()}")
    with writing(), pending_output(tmp):
        try:
            tmp.write_text(text)
            commit(lambda: os.replace(tmp, target), target)
        finally:
            tmp.unlink(missing_ok=True)


@contextmanager
def staged_folder(target):
    """Yield a temporary sibling folder; on success its files move into ``target`` through :func:`commit`.

    So a folder of several outputs (plots, PLY files) gets all of them or, on a signal, none.
    """
    target = Path(target)
    parent = target.parent if str(target.parent) else Path(".")
    parent.mkdir(parents=True, exist_ok=True)
    with writing():
        tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.tmp-", dir=parent))
        with pending_output(tmp):
            try:
                yield tmp

                def move():
                    target.mkdir(parents=True, exist_ok=True)
                    for f in sorted(tmp.iterdir()):
                        os.replace(f, target / f.name)

                commit(move, target)
            finally:
                shutil.rmtree(tmp, ignore_errors=True)


def run_interruptible(fn, *args, load_native, message_out=None, **kwargs):
    """Call ``fn(*args, **kwargs)`` in a worker thread; SIGINT/SIGTERM stop the process cleanly.

    ``load_native()`` is called first, before our handlers are installed: it
    imports the native libraries that install signal handlers of their own
    (pycolmap's glog replaces SIGTERM's when first imported), so that ours
    come after theirs. The command line passes
    :func:`colmap_linf.colmap_io.load_native`; it is a parameter so that this
    module, which the adapter uses for its commit gate, does not import the
    adapter. Returns what ``fn`` returns and re-raises what it raises.
    Outside the main thread (where signals cannot be handled) ``fn`` is simply
    called.
    """
    if threading.current_thread() is not threading.main_thread():
        return fn(*args, **kwargs)
    load_native()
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
