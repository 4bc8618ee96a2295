"""``colmap-linf view MODEL_DIR``: a model in 3D (open3d), in a window or rendered to a PNG."""

from __future__ import annotations

from pathlib import Path

import click

from .. import progress
from ..errors import ColmapLinfError, InputError
from ..log import configure
from .errors import one_line_errors
from .options import quiet_option, verbose_option
from .output import cli_progress, log_level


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
@quiet_option()
@verbose_option("COLMAP's / open3d's own output")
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
    from .. import viewer

    configure(log_level(quiet, verbose))
    if snapshot is None:
        w, h = width or 1280, height or 960
    else:
        w, h = width or 1024, height or 768
    with one_line_errors(writes=False):
        _check_view_target(snapshot)
        with cli_progress(not quiet, verbose):
            geom = _geometry(model_dir, compare_dir, lines, w / h, quiet_colmap=not verbose)
            if snapshot is not None:
                _render(geom, snapshot, w, h, point_size, quiet_colmap=not verbose)
    if not quiet:
        click.echo(_view_message(geom.summary, snapshot, compared=compare_dir is not None, lines=lines))
    if snapshot is None:
        with one_line_errors(writes=False):
            viewer.show_window(geom, w, h, title=f"colmap-linf {model_dir}", quiet=not verbose)


def _check_view_target(snapshot) -> None:
    """A window needs a display; a snapshot a PNG or JPEG file name."""
    from .. import viewer

    if snapshot is None and not viewer.has_display():
        raise ColmapLinfError("no display found (DISPLAY is not set): use --snapshot out.png")
    if snapshot is not None and snapshot.suffix.lower() not in (".png", ".jpg", ".jpeg"):
        raise ColmapLinfError(f"--snapshot {str(snapshot)!r}: the file name must end in .png or .jpg")


def _geometry(model_dir, compare_dir, lines: bool, aspect: float, quiet_colmap: bool):
    """Read the model (and the compared one) and build what is drawn."""
    from .. import colmap_io, viewer
    from ..colmap_io.model_view import model_view

    with progress.stage("reading model"):
        before = model_view(colmap_io.read_reconstruction(model_dir, quiet=quiet_colmap))
    after = None
    if compare_dir is not None:
        with progress.stage("reading the compared model"):
            after = model_view(colmap_io.read_reconstruction(compare_dir, quiet=quiet_colmap))
    with progress.stage("building geometry"):
        return viewer.build_geometry(before, after, viewer.ViewOptions(lines=lines, aspect=aspect))


def _render(geom, snapshot: Path, w: int, h: int, point_size: float, quiet_colmap: bool) -> None:
    """Render offscreen to ``snapshot``."""
    from .. import viewer

    with progress.stage("rendering"):
        try:
            snapshot.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise InputError(f"cannot write the snapshot {str(snapshot)!r}: {exc.strerror}") from None
        viewer.render_snapshot(geom, snapshot, w, h, point_size, quiet=quiet_colmap)


def _view_message(s: dict, snapshot, compared: bool, lines: bool) -> str:
    """The one line ``view`` prints: what is drawn (and where the snapshot went)."""
    msg = f"{s['points']} points, {s['cameras']} cameras"
    if compared:
        msg += (f", {s['removed_points']} removed points (red), {s['points_moved']} moved points"
                f"{' (lines)' if lines else ''}, camera colour: dark blue = no shift, yellow = "
                f"{s['max_camera_shift']:.4g} (largest centre shift)")
    return f"wrote {snapshot}: {msg}" if snapshot is not None else msg
