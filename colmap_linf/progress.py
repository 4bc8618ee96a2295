"""A progress hook: the library reports stages and steps, a front end shows them.

The library never prints. It marks the stages that may take more than a
moment (``with progress.stage("reading model"):``, or the ``@progress.staged``
decorator) and the steps inside them (``progress.step("LP solve")``, one per
solver call / estimator iteration). By default the reporter is a no-op; the
CLI installs a rich-based one (:mod:`colmap_linf.cli.output`) with
:func:`reporting`.

A reporter is any object with the three methods of :class:`Reporter`.
"""

from __future__ import annotations

import contextlib
import functools
import threading
from collections.abc import Iterator

_local = threading.local()


class Reporter:
    """The no-op reporter; subclass and override to show progress."""

    def begin(self, key: int, description: str, total: int | None) -> None:
        """A stage starts; ``total`` steps if known."""

    def advance(self, key: int, steps: int, note: str | None) -> None:
        """``steps`` more steps of stage ``key`` are done; ``note`` says which."""

    def end(self, key: int) -> None:
        """Stage ``key`` is over."""


_NOOP = Reporter()
_current: Reporter = _NOOP
_next_key = [0]


def get_reporter() -> Reporter:
    return _current


def set_reporter(reporter: Reporter | None) -> Reporter:
    """Install ``reporter`` (None: the no-op one); returns the previous one."""
    global _current
    previous, _current = _current, (reporter or _NOOP)
    return previous


@contextlib.contextmanager
def reporting(reporter: Reporter | None) -> Iterator[Reporter]:
    """Use ``reporter`` for the duration of the block."""
    previous = set_reporter(reporter)
    try:
        yield get_reporter()
    finally:
        set_reporter(previous)


def _stack() -> list:
    if not hasattr(_local, "stack"):
        _local.stack = []
    return _local.stack


class Stage:
    """One running stage; :meth:`advance` reports steps."""

    def __init__(self, key: int, reporter: Reporter):
        self.key = key
        self.reporter = reporter
        self.done = 0

    def advance(self, steps: int = 1, note: str | None = None) -> None:
        self.done += steps
        self.reporter.advance(self.key, steps, note)


@contextlib.contextmanager
def stage(description: str, total: int | None = None) -> Iterator[Stage]:
    """Report a stage around the block."""
    reporter = _current
    _next_key[0] += 1
    st = Stage(_next_key[0], reporter)
    reporter.begin(st.key, description, total)
    _stack().append(st)
    try:
        yield st
    finally:
        _stack().pop()
        reporter.end(st.key)


def staged(description: str):
    """Decorator: run the function inside ``stage(description)``."""

    def wrap(fn):
        @functools.wraps(fn)
        def inner(*args, **kwargs):
            with stage(description):
                return fn(*args, **kwargs)

        return inner

    return wrap


def step(note: str | None = None, steps: int = 1) -> None:
    """One step of the innermost running stage (nothing if no stage runs)."""
    stack = _stack()
    if stack:
        stack[-1].advance(steps, note)
