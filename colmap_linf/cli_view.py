"""The ``view`` and ``inspect`` commands, rich output and progress, and the extras of ``clean``.

Registered in :mod:`colmap_linf.cli` with :func:`register`. The ``clean``
command calls :func:`cli_progress` (a rich progress display on a terminal),
:func:`clean_extras` (``--plots`` and ``--export-ply``) and
:func:`print_clean_summary` (the summary as a rich table).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import sys
import time
from pathlib import Path

import click

from . import progress
from .errors import ColmapLinfError, InputError
from .log import configure, logger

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


# ----------------------------------------------------------------------------- output


def _console():
    from rich.console import Console

    stream = click.get_text_stream("stdout")
    try:
        terminal = stream.isatty()
    except (AttributeError, ValueError):
        terminal = False
    return Console(file=stream, highlight=False, soft_wrap=False, width=None if terminal else 120)


def _fmt(x, digits=3) -> str:
    if isinstance(x, float):
        return f"{x:.{digits}f}" if x == x else "-"
    return str(x)


def print_clean_summary(result) -> None:
    """The summary of ``clean`` as a rich table on stdout."""
    from rich.table import Table

    c, b, a, t = result.counts, result.before, result.after, result.timings
    table = Table(title="colmap-linf clean", title_justify="left")
    table.add_column("")
    table.add_column("before", justify="right")
    table.add_column("after", justify="right")
    table.add_row("observations", str(c["observations_before"]), str(c["observations_after"]))
    table.add_row("3D points", str(c["points_before"]), str(c["points_after"]))
    table.add_row("reproj. error median px", _fmt(b.median), _fmt(a.median))
    table.add_row("reproj. error p95 px", _fmt(b.p95), _fmt(a.p95))
    table.add_row("reproj. error max px", _fmt(b.max), _fmt(a.max))
    table.add_row("behind camera", str(b.behind_camera), str(a.behind_camera))
    con = _console()
    con.print(table)
    con.print(result.removal_line())
    if c.get("far_points"):
        con.print(f"far points (below the triangulation angle): {c['far_points']}")
    con.print("seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in t.items()))


def check_output_dirs(*dirs) -> None:
    """Fail before any work if an output folder cannot be created (nothing is written on bad input)."""
    for d in dirs:
        if d is None:
            continue
        d = Path(d)
        if d.exists() and not d.is_dir():
            raise InputError(f"{str(d)!r} exists and is not a folder")
        missing = []
        probe = d
        while not probe.exists():
            missing.append(probe)
            probe = probe.parent
        try:  # create and remove again what did not exist: proves it can be created
            d.mkdir(parents=True, exist_ok=True)
            for m in missing:
                m.rmdir()
        except OSError as exc:
            raise InputError(f"cannot create {str(d)!r}: {exc.strerror or exc}") from None


def clean_extras(result, model_dir, plots_dir=None, ply_dir=None, quiet_colmap: bool = True) -> dict:
    """Write ``clean --plots`` and ``--export-ply`` outputs; returns what was written (for the report)."""
    if plots_dir is None and ply_dir is None:
        return {}
    try:
        return _clean_extras(result, model_dir, plots_dir, ply_dir, quiet_colmap)
    except OSError as exc:
        raise InputError(f"cannot write {exc.filename or 'the output'}: {exc.strerror or exc}") from None


def _clean_extras(result, model_dir, plots_dir, ply_dir, quiet_colmap) -> dict:
    from . import colmap_io, interrupt
    from .colmap_io.model_view import model_view, observation_errors

    def moved(path, tmp, target) -> str:  # a path written in the staging folder, as it is after the commit
        return str(Path(target) / Path(path).relative_to(tmp))

    out: dict = {}
    with progress.stage("reading the input again"):
        before_rec = colmap_io.read_reconstruction(model_dir, quiet=quiet_colmap)
    before, after = model_view(before_rec), model_view(result.reconstruction)
    if ply_dir is not None:
        from .ply import export_clean_ply

        with progress.stage("writing PLY files"), interrupt.staged_folder(ply_dir) as tmp:
            written = export_clean_ply(tmp, before, after)
        out["ply"] = {k: {"path": moved(p, tmp, ply_dir), "points": n} for k, (p, n) in written.items()}
    if plots_dir is not None:
        from .plots import clean_plot_data, write_plots

        data = clean_plot_data(before, after, observation_errors(before_rec),
                               observation_errors(result.reconstruction), result.removed[:, 0])
        with progress.stage("writing plots"), interrupt.staged_folder(plots_dir) as tmp:
            plots = write_plots(tmp, data)
        out["plots"] = {k: moved(p, tmp, plots_dir) for k, p in plots.items()}
    return out


def _fail(exc: ColmapLinfError):
    raise click.ClickException(str(exc)) from None


# ----------------------------------------------------------------------------- inspect


@click.command("inspect")
@click.argument("model_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--min-tri-angle", default=0.5, show_default=True, type=click.FloatRange(min=0),
              help="Degrees; points with a smaller triangulation angle get a warning.")
@click.option("--min-observations", default=15, show_default=True, type=click.IntRange(min=0),
              help="Registered images with fewer observations get a warning.")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON on stdout (nothing else).")
@click.option("-q", "--quiet", is_flag=True, help="Print nothing but errors.")
@click.option("-v", "--verbose", is_flag=True, help="Debug logging, and COLMAP's own log output.")
def inspect_command(model_dir, min_tri_angle, min_observations, as_json, quiet, verbose):
    """Statistics and warnings of the COLMAP model in MODEL_DIR.

    Images (registered or not), cameras, rigs, frames, points, observations,
    track lengths and reprojection errors (recomputed from poses, points and
    2D observations, not COLMAP's cached values), with warnings about points
    behind cameras, points with a tiny triangulation angle and images with
    very few observations.

    \b
    Example:
        colmap-linf inspect sparse/0
        colmap-linf inspect sparse/0 --json > stats.json
    """
    from .model_statistics import InspectOptions, inspect_model

    configure(-1 if (quiet or as_json) else (1 if verbose else 0))
    try:
        with cli_progress(not (quiet or as_json), verbose):
            data = inspect_model(model_dir, InspectOptions(min_triangulation_angle=min_tri_angle,
                                                           min_image_observations=min_observations),
                                 quiet_colmap=not verbose)
    except ColmapLinfError as exc:
        _fail(exc)
    if as_json:
        click.echo(json.dumps(data))
    elif not quiet:
        print_inspect(data)


def print_inspect(data: dict) -> None:
    from rich.table import Table

    con = _console()
    im, fr = data["images"], data["frames"]
    t = Table(title=f"colmap-linf inspect {data['model']}", title_justify="left", show_header=False)
    t.add_column("")
    t.add_column("", justify="right")
    t.add_row("images", f"{im['total']} ({im['registered']} registered, {im['unregistered']} not)")
    t.add_row("cameras", f"{len(data['cameras'])}: " + ", ".join(f"{n} {m}" for m, n in data["camera_models"].items()))
    t.add_row("rigs", f"{len(data['rigs'])} (sensors: {', '.join(str(r['sensors']) for r in data['rigs'])})")
    t.add_row("frames", f"{fr['total']} ({fr['registered']} registered)")
    t.add_row("3D points", f"{data['points3D_total']} ({data['points_observed']} observed in registered images)")
    t.add_row("observations", str(data["observations"]))
    con.print(t)
    d = Table(title="distributions", title_justify="left")
    cols = ["min", "p5", "p25", "p50", "p75", "p95", "p99", "max", "mean"]
    d.add_column("")
    for c in cols:
        d.add_column(c, justify="right")
    for key, label, digits in (("track_length", "track length", 1),
                               ("observations_per_image", "observations / image", 1),
                               ("reprojection_error_px", "reproj. error px", 3),
                               ("triangulation_angle_deg", "triangulation angle deg", 2)):
        dist = data.get(key)
        if not dist or not dist.get("count"):
            continue
        d.add_row(label, *[_fmt(float(dist[c]), digits) if c in dist else "-" for c in cols])
    if d.row_count:
        con.print(d)
    if data["warnings"]:
        con.print("[bold]warnings[/bold]")
        for w in data["warnings"]:
            con.print(f"  - {w['message']}", markup=False)
    else:
        con.print("no warnings")


# ----------------------------------------------------------------------------- view


@click.command("view")
@click.argument("model_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--compare", "compare_dir", type=click.Path(file_okay=False, path_type=Path),
              help="A cleaned version of the model: show removed points (red), moved points and cameras.")
@click.option("--snapshot", type=click.Path(dir_okay=False, path_type=Path),
              help="Render offscreen to this PNG instead of opening a window (no display or GPU needed).")
@click.option("--width", default=None, type=click.IntRange(min=16, max=8192),
              help="Image / window width in pixels [default: 1024 snapshot, 1280 window].")
@click.option("--height", default=None, type=click.IntRange(min=16, max=8192),
              help="Image / window height in pixels [default: 768 snapshot, 960 window].")
@click.option("--lines/--no-lines", default=True, show_default=True,
              help="Lines from old to new position of moved points (key L toggles them in the window).")
@click.option("--point-size", default=0.0, type=click.FloatRange(min=0),
              help="Point size in pixels for the snapshot [default: from the image size].")
@click.option("-q", "--quiet", is_flag=True, help="Print nothing but errors.")
@click.option("-v", "--verbose", is_flag=True, help="Debug logging, and COLMAP's / open3d's own output.")
def view_command(model_dir, compare_dir, snapshot, width, height, lines, point_size, quiet, verbose):
    """Show a model in 3D (open3d), optionally against its cleaned version.

    Cameras are drawn as frustums (with --compare: coloured by how far their
    centre moved, dark blue = not at all, yellow = the largest shift), points
    in their stored colours, removed points in red, moved points with a line
    from the old to the new position.

    \b
    Example:
        colmap-linf view sparse/0 --compare sparse_clean
        colmap-linf view sparse/0 --compare sparse_clean --snapshot view.png --width 800 --height 600
    """
    from . import colmap_io, viewer
    from .colmap_io.model_view import model_view

    configure(-1 if quiet else (1 if verbose else 0))
    try:
        if snapshot is None and not viewer.has_display():
            raise ColmapLinfError("no display found (DISPLAY is not set): use --snapshot out.png")
        if snapshot is not None and snapshot.suffix.lower() not in (".png", ".jpg", ".jpeg"):
            raise ColmapLinfError(f"--snapshot {str(snapshot)!r}: the file name must end in .png or .jpg")
        with cli_progress(not quiet, verbose):
            with progress.stage("reading model"):
                before = model_view(colmap_io.read_reconstruction(model_dir, quiet=not verbose))
            after = None
            if compare_dir is not None:
                with progress.stage("reading the compared model"):
                    after = model_view(colmap_io.read_reconstruction(compare_dir, quiet=not verbose))
            with progress.stage("building geometry"):
                w, h = (width or 1024, height or 768) if snapshot is not None else (width or 1280, height or 960)
                geom = viewer.build_geometry(before, after, viewer.ViewOptions(lines=lines, aspect=w / h))
            if snapshot is not None:
                with progress.stage("rendering"):
                    try:
                        snapshot.parent.mkdir(parents=True, exist_ok=True)
                    except OSError as exc:
                        raise InputError(f"cannot write the snapshot {str(snapshot)!r}: {exc.strerror}") from None
                    viewer.render_snapshot(geom, snapshot, w, h, point_size,
                                           quiet=not verbose)
    except ColmapLinfError as exc:
        _fail(exc)
    s = geom.summary
    if not quiet:
        msg = f"{s['points']} points, {s['cameras']} cameras"
        if after is not None:
            msg += (f", {s['removed_points']} removed points (red), {s['points_moved']} moved points"
                    f"{' (lines)' if lines else ''}, camera colour: dark blue = no shift, yellow = "
                    f"{s['max_camera_shift']:.4g} (largest centre shift)")
        click.echo(f"wrote {snapshot}: {msg}" if snapshot is not None else msg)
    if snapshot is None:
        try:
            viewer.show_window(geom, w, h, title=f"colmap-linf {model_dir}",
                               quiet=not verbose)
        except ColmapLinfError as exc:
            _fail(exc)


def register(cli) -> None:
    """Add ``view`` and ``inspect`` to the ``colmap-linf`` group."""
    cli.add_command(view_command)
    cli.add_command(inspect_command)
