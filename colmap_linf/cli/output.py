"""What the commands print and write besides the model: the summary, the progress display, the JSON report.

:func:`clean_summary` is the one summary of a cleaning run (``clean`` and
``clean-partitioned``), :func:`print_summary` prints it as a rich table on
stdout. :func:`cli_progress` installs a progress display on stderr for the
stages the library reports through :mod:`colmap_linf.progress`.
:func:`write_report` writes the JSON report atomically. Nothing here imports
rich before it prints (``--help`` stays light).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from .. import interrupt, progress
from ..errors import InputError
from ..log import logger


def log_level(quiet: bool, verbose: bool) -> int:
    """The level of :func:`colmap_linf.log.configure`: -1 quiet (also for JSON on stdout), 1 verbose, else 0."""
    return -1 if quiet else (1 if verbose else 0)


# ----------------------------------------------------------------------------- the summary


@dataclass
class Summary:
    """The summary of a cleaning run: a table of figures before and after, then lines below it."""

    title: str
    rows: list[tuple[str, str, str]]  # (figure, before, after)
    lines: list[str]


def clean_summary(result, command: str = "clean") -> Summary:
    """The summary of a :class:`~colmap_linf.pipeline.options.CleanResult` (``colmap-linf COMMAND``)."""
    c, b, a, t = result.counts, result.before, result.after, result.timings
    rows = [
        ("observations", str(c["observations_before"]), str(c["observations_after"])),
        ("3D points", str(c["points_before"]), str(c["points_after"])),
        ("reproj. error median px", fmt_number(b.median), fmt_number(a.median)),
        ("reproj. error p95 px", fmt_number(b.p95), fmt_number(a.p95)),
        ("reproj. error max px", fmt_number(b.max), fmt_number(a.max)),
        ("behind camera", str(b.behind_camera), str(a.behind_camera)),
    ]
    lines = [result.removal_line()]
    if c.get("far_points"):
        lines.append(f"far points (below the triangulation angle): {c['far_points']}")
    lines.append("seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in t.items()))
    return Summary(title=f"colmap-linf {command}", rows=rows, lines=lines)


def print_summary(summary: Summary) -> None:
    """The summary as a rich table on stdout, its lines below."""
    from rich.table import Table

    table = Table(title=summary.title, title_justify="left")
    table.add_column("")
    table.add_column("before", justify="right")
    table.add_column("after", justify="right")
    for row in summary.rows:
        table.add_row(*row)
    con = console()
    con.print(table)
    for line in summary.lines:
        con.print(line)


def console():
    """A rich console on stdout (120 columns unless it is a terminal)."""
    from rich.console import Console

    stream = sys.stdout  # at call time: click's CliRunner replaces it
    try:
        terminal = stream.isatty()
    except (AttributeError, ValueError):
        terminal = False
    return Console(file=stream, highlight=False, soft_wrap=False, width=None if terminal else 120)


def fmt_number(x, digits: int = 3) -> str:
    """A float with ``digits`` decimals (nan: ``-``), anything else as ``str``."""
    if isinstance(x, float):
        return f"{x:.{digits}f}" if x == x else "-"
    return str(x)


# ----------------------------------------------------------------------------- the JSON report


def check_report_path(report, model_dir) -> None:
    """Refuse a report inside the input folder (before any work)."""
    if report is not None and Path(model_dir).resolve() in Path(report).resolve().parents:
        raise InputError(f"the report {str(report)!r} is inside the input folder: write it elsewhere")


def write_report(report: Path, data: dict) -> None:
    """The JSON report, atomically (complete or absent, also on a signal)."""
    interrupt.write_text_atomic(report, json.dumps(data, indent=1))


# ----------------------------------------------------------------------------- progress


class RichReporter(progress.Reporter):
    """Shows each running stage as a rich progress line (spinner, steps, elapsed time)."""

    def __init__(self, console):
        from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

        self.progress = Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                                 console=console, transient=True)
        self.tasks: dict[int, tuple[int, str]] = {}

    def begin(self, key, description, total):
        self.tasks[key] = (self.progress.add_task(description, total=total), description)

    def advance(self, key, steps, note):
        if key in self.tasks:
            task, desc = self.tasks[key]
            done = self.progress.tasks[[t.id for t in self.progress.tasks].index(task)].completed + steps
            self.progress.update(task, advance=steps,
                                 description=f"{desc}: {int(done)} step{'s' if done != 1 else ''}"
                                             + (f", last {note}" if note else ""))

    def end(self, key):
        if key in self.tasks:
            self.progress.remove_task(self.tasks.pop(key)[0])


class LogReporter(progress.Reporter):
    """Logs stage times and steps at debug level (``--verbose`` without a terminal)."""

    def __init__(self):
        self.started: dict[int, tuple[float, str]] = {}

    def begin(self, key, description, total):
        self.started[key] = (time.perf_counter(), description)

    def advance(self, key, steps, note):
        if key in self.started:
            logger.debug("%s: %s", self.started[key][1], note or "step")

    def end(self, key):
        t0, desc = self.started.pop(key, (time.perf_counter(), "?"))
        logger.debug("%s: %.2f s", desc, time.perf_counter() - t0)


@contextlib.contextmanager
def cli_progress(enabled: bool = True, verbose: bool = False):
    """Install a rich progress display on stderr if it is a terminal (else debug logging if verbose).

    The display writes to a duplicate of the terminal's file descriptor, so
    hiding COLMAP's output (which redirects fd 2) does not swallow it.
    """
    if not enabled:
        yield
        return
    stream = None
    try:
        isatty = sys.stderr.isatty()
    except (AttributeError, ValueError):
        isatty = False
    if isatty:
        try:
            from rich.console import Console

            stream = os.fdopen(os.dup(sys.stderr.fileno()), "w", buffering=1)
            reporter = RichReporter(Console(file=stream))
        except (ImportError, OSError):
            reporter = LogReporter() if verbose else None
    else:
        reporter = LogReporter() if verbose else None
    try:
        with progress.reporting(reporter):
            if isinstance(reporter, RichReporter):
                with reporter.progress, _log_through(reporter.progress.console):
                    yield
            else:
                yield
    finally:
        if stream is not None:
            stream.close()


class _ConsoleHandler(logging.Handler):
    """A log handler printing through a rich console (``[colmap-linf] message``)."""

    def __init__(self, console, level):
        super().__init__(level)
        self.console = console
        self.setFormatter(logging.Formatter("[colmap-linf] %(message)s"))

    def emit(self, record):
        try:
            self.console.print(self.format(record), markup=False, highlight=False)
        except Exception:  # never let logging break a run
            self.handleError(record)


@contextlib.contextmanager
def _log_through(console):
    """While the progress display runs, log lines go through its console (above the display)."""
    saved = list(logger.handlers)
    handler = _ConsoleHandler(console, logging.NOTSET)
    logger.handlers = [handler]
    try:
        yield
    finally:
        logger.handlers = saved
