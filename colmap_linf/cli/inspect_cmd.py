"""``colmap-linf inspect MODEL_DIR``: statistics and warnings of a model (a rich table, or JSON)."""

from __future__ import annotations

import json
from pathlib import Path

import click

from ..log import configure
from .errors import one_line_errors
from .options import json_option, quiet_option, verbose_option
from .output import cli_progress, console, fmt_number, log_level


@click.command("inspect")
@click.argument("model_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("--min-tri-angle", default=0.5, show_default=True, type=click.FloatRange(min=0),
              help="Degrees; points with a smaller triangulation angle get a warning.")
@click.option("--min-observations", default=15, show_default=True, type=click.IntRange(min=0),
              help="Registered images with fewer observations get a warning.")
@json_option("the figures")
@quiet_option()
@verbose_option()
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
    from ..model_statistics import InspectOptions, inspect_model

    configure(log_level(quiet or as_json, verbose))
    with one_line_errors(writes=False), cli_progress(not (quiet or as_json), verbose):
        data = inspect_model(model_dir, InspectOptions(min_triangulation_angle=min_tri_angle,
                                                       min_image_observations=min_observations),
                             quiet_colmap=not verbose)
    if as_json:
        click.echo(json.dumps(data))
    elif not quiet:
        print_inspect(data)


def print_inspect(data: dict) -> None:
    """The figures of ``inspect`` as rich tables on stdout, then the warnings."""
    from rich.table import Table

    con = console()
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
        d.add_row(label, *[fmt_number(float(dist[c]), digits) if c in dist else "-" for c in cols])
    if d.row_count:
        con.print(d)
    if data["warnings"]:
        con.print("[bold]warnings[/bold]")
        for w in data["warnings"]:
            con.print(f"  - {w['message']}", markup=False)
    else:
        con.print("no warnings")
