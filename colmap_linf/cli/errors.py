"""The one mapping of exceptions to one-line messages and exit statuses of ``colmap-linf``.

Bad input is one line on stderr (``Error: ...``) and exit status 1, never a
traceback. A command that writes outputs adds what it had written when the
error came (:func:`written_suffix`). Ctrl-C or SIGTERM outside the worker
thread exits 128 + the signal number with one line saying what exists (in the
worker thread :func:`~colmap_linf.interrupt.run_interruptible` does the same).
"""

from __future__ import annotations

import contextlib
import signal
import sys
from collections.abc import Iterator
from typing import NoReturn

import click

from .. import interrupt
from ..errors import ColmapLinfError


def written_suffix() -> str:
    """For an error after some output was committed: what exists (empty if nothing)."""
    summary = interrupt.outputs_summary()
    return "" if summary == "nothing was written" else f" ({summary})"


def interrupted_exit(signum: int = signal.SIGINT) -> NoReturn:
    """A KeyboardInterrupt outside the worker thread: say what exists, exit 128 + signal."""
    click.echo(f"Error: interrupted: {interrupt.outputs_summary()}", err=True)
    raise SystemExit(128 + signum)


@contextlib.contextmanager
def one_line_errors(*, writes: bool = True, bugs: bool = False, verbose: bool = False) -> Iterator[None]:
    """Turn what the block raises into one line on stderr and a non-zero exit.

    Parameters
    ----------
    writes : bool
        The command writes outputs: a :class:`~colmap_linf.errors.ColmapLinfError`
        says what was written before it, and Ctrl-C exits 130 saying what
        exists. Without (``inspect``, ``view``): the error's message alone,
        and Ctrl-C is click's ("Aborted!").
    bugs : bool
        Map an out-of-memory error and any other exception too (``clean``);
        without, they propagate with their traceback.
    verbose : bool
        With ``bugs``: re-raise any other exception with its traceback (``-v``).
    """
    try:
        yield
    except ColmapLinfError as exc:
        raise click.ClickException(f"{exc}{written_suffix() if writes else ''}") from None
    except KeyboardInterrupt:
        if not writes:
            raise
        interrupted_exit()
    except MemoryError:
        if not bugs:
            raise
        raise click.ClickException(f"out of memory: {interrupt.outputs_summary()}; lower --max-memory to be "
                                   f"refused early, or use --fix-cameras") from None
    except Exception as exc:  # a bug: still one line and no output, unless --verbose asks for the traceback
        if not bugs or verbose:
            raise
        raise click.ClickException(f"internal error ({type(exc).__name__}: {exc}); "
                                   f"{interrupt.outputs_summary()}; rerun with -v for the traceback") from None


def exit_status(code) -> int:
    """What ``sys.exit(code)`` would make the exit status (a message is printed to stderr, as it does)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1
