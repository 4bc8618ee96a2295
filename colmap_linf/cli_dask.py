"""The Dask commands of ``colmap-linf``: ``clean-many`` and ``clean-partitioned``.

Registered on the main group by :func:`register` (called at the bottom of
:mod:`colmap_linf.cli`). Each command parses, calls one library function,
maps errors to one line on stderr and a non-zero exit.
"""

from __future__ import annotations

from pathlib import Path

import click

from .errors import ColmapLinfError
from .log import configure


def _estimator_names() -> list[str]:
    from .estimators import ESTIMATORS

    return sorted(ESTIMATORS)


def _solver_names() -> list[str]:
    from .solvers import BACKENDS

    return sorted(BACKENDS)


def _clean_options(fn):
    """The estimator options shared with ``colmap-linf clean``."""
    opts = [
        click.option("--sigma", default="auto", show_default=True,
                     help="Inlier threshold in pixels, or 'auto' (per model)."),
        click.option("--estimator", default="l1", show_default=True, type=click.Choice(_estimator_names())),
        click.option("--solver", default=None, type=click.Choice(_solver_names()),
                     help="LP backend [default: the library default]."),
        click.option("--min-track-length", default=2, show_default=True, type=click.IntRange(min=2)),
        click.option("--outlier-factor", default=0.25, show_default=True,
                     type=click.FloatRange(min=0, min_open=True)),
        click.option("--depth-weighted", is_flag=True, help="Second L1 pass weighted by 1/depth."),
        click.option("--norm", default="inf", show_default=True, type=click.Choice(["inf", "1"])),
        click.option("--min-tri-angle", default=0.5, show_default=True, type=click.FloatRange(min=0)),
        click.option("--far-points", default="keep", show_default=True, type=click.Choice(["keep", "drop"])),
        click.option("--time-limit", default=None, type=click.FloatRange(min=0, min_open=True),
                     help="Seconds allowed per solver call."),
        click.option("--workers", type=click.IntRange(min=1), default=None,
                     help="Workers of the local Dask cluster [default: one per core]."),
        click.option("--scheduler", default=None,
                     help="Address of a running Dask scheduler (e.g. tcp://10.0.0.5:8786) instead of a local cluster."),
        click.option("--overwrite", is_flag=True, help="Replace existing outputs."),
        click.option("-q", "--quiet", is_flag=True, help="Print nothing but errors."),
        click.option("-v", "--verbose", is_flag=True, help="Debug logging, and COLMAP's own log output."),
    ]
    for opt in reversed(opts):
        fn = opt(fn)
    return fn


def _make_clean_options(kw):
    from .cleaning import CleanOptions
    from .cli import _sigma

    opts = CleanOptions(
        sigma=_sigma(None, None, kw["sigma"]), estimator=kw["estimator"], min_track_length=kw["min_track_length"],
        outlier_factor=kw["outlier_factor"], depth_weighted=kw["depth_weighted"], norm=kw["norm"],
        min_triangulation_angle=kw["min_tri_angle"], far_points=kw["far_points"], time_limit=kw["time_limit"],
        quiet_colmap=not kw["verbose"],
    )
    if kw["solver"]:
        opts.solver = kw["solver"]
    return opts


@click.command("clean-many")
@click.argument("input_glob", nargs=-1, required=True)
@click.option("-o", "--output", "out_root", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Root folder: OUT_ROOT/<name>/sparse, OUT_ROOT/<name>/report.json, OUT_ROOT/summary.{json,md}.")
@_clean_options
def clean_many_command(input_glob, out_root, **kw):
    """Clean every model folder matching INPUT_GLOB, one Dask task per model.

    Quote the glob so that the shell does not expand it. One model that cannot
    be cleaned is reported (in the summary and its report.json) and does not
    stop the others; the exit status is 1 if any model failed.

    \b
    Example:
        colmap-linf clean-many 'captures/*/sparse/0' -o cleaned --workers 4
        colmap-linf clean-many 'captures/*/sparse/0' -o cleaned --scheduler tcp://10.0.0.5:8786
    """
    from .batch import clean_many, plan, summary_table
    from .parallel import make_executor

    configure(-1 if kw["quiet"] else (1 if kw["verbose"] else 0))
    try:
        opts = _make_clean_options(kw)
        plan(list(input_glob), out_root)  # fail on an empty glob before a cluster starts
        with make_executor(kw["workers"], kw["scheduler"], serial_if_unset=False) as executor:
            result = clean_many(list(input_glob), out_root, opts, executor=executor, overwrite=kw["overwrite"])
    except ColmapLinfError as exc:
        raise click.ClickException(str(exc)) from None
    except KeyboardInterrupt:
        raise click.ClickException("interrupted") from None
    if not kw["quiet"]:
        click.echo(summary_table(result.rows))
    for row in result.failed:
        click.echo(f"Error: {row['name']}: {row.get('error', 'failed')}", err=True)
    if result.failed:
        raise SystemExit(1)


@click.command("clean-partitioned")
@click.argument("model_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(path_type=Path),
              help="Folder for the cleaned model (must not exist unless --overwrite).")
@click.option("--max-frames", default=40, show_default=True, type=click.IntRange(min=2),
              help="Frames per cluster before the overlap is added.")
@click.option("--overlap", default=0.25, show_default=True, type=click.FloatRange(0, 1),
              help="Each cluster grows by this fraction of its frames.")
@click.option("--merge-rule", default="track", show_default=True, type=click.Choice(["track", "any", "all"]),
              help="How the clusters' outlier decisions are merged (see docs).")
@click.option("--final-pass", default="ba", show_default=True, type=click.Choice(["ba", "lp", "none"]),
              help="One pass on the merged model: bundle adjustment, one L1 LP, or none.")
@click.option("--report", type=click.Path(dir_okay=False, path_type=Path), help="Write all figures to this JSON file.")
@click.option("--format", "fmt", type=click.Choice(["bin", "txt"]), default=None,
              help="Output format [default: the input's].")
@_clean_options
def clean_partitioned_command(model_dir, out_dir, max_frames, overlap, merge_rule, final_pass, report, fmt, **kw):
    """Clean MODEL_DIR cluster by cluster (overlapping frame clusters as Dask tasks), merge, one final pass.

    For models whose single LP does not fit one machine. Without --workers or
    --scheduler the clusters run on a local cluster with one worker per core.

    \b
    Example:
        colmap-linf clean-partitioned city/sparse/0 -o city_clean --max-frames 60 --scheduler tcp://10.0.0.5:8786
    """
    import json

    from .cli import format_summary
    from .parallel import make_executor
    from .partition import PartitionOptions, clean_partitioned_model

    configure(-1 if kw["quiet"] else (1 if kw["verbose"] else 0))
    try:
        opts = _make_clean_options(kw)
        popts = PartitionOptions(max_frames=max_frames, overlap=overlap, merge_rule=merge_rule, final_pass=final_pass)
        with make_executor(kw["workers"], kw["scheduler"], serial_if_unset=False) as opts.executor:
            result = clean_partitioned_model(model_dir, out_dir, opts, popts, fmt=fmt, overwrite=kw["overwrite"])
    except ColmapLinfError as exc:
        raise click.ClickException(str(exc)) from None
    except KeyboardInterrupt:
        raise click.ClickException("interrupted: nothing was written") from None
    data = result.report()
    data.update(input=str(model_dir), output=str(out_dir))
    if report is not None:
        report.parent.mkdir(parents=True, exist_ok=True)
        report.write_text(json.dumps(data, indent=1))
    if not kw["quiet"]:
        click.echo(format_summary(result))


def register(group) -> None:
    """Add the Dask commands to the ``colmap-linf`` group."""
    group.add_command(clean_many_command)
    group.add_command(clean_partitioned_command)
