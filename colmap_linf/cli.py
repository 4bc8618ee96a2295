"""The ``colmap-linf`` command line: each command parses, calls one library function, maps errors."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import click

from . import __version__
from .errors import ColmapLinfError, InputError
from .interrupt import run_interruptible
from .log import configure, logger


def _sigma(ctx, param, value: str) -> float | str:
    if str(value).strip().lower() == "auto":
        return "auto"
    try:
        sigma = float(value)
    except ValueError:
        raise click.BadParameter(f"{value!r} is neither a number of pixels nor 'auto'") from None
    if not 0 < sigma < float("inf"):
        raise click.BadParameter(f"must be a positive number of pixels, not {value}")
    return sigma


def _estimator_names() -> list[str]:
    from .estimators import ESTIMATORS

    return sorted(ESTIMATORS)


def _solver_names() -> list[str]:
    from .solvers import BACKENDS

    return sorted(BACKENDS)


def format_summary(result) -> str:
    """The short human summary printed after ``clean``."""
    c, b, a, t = result.counts, result.before, result.after, result.timings
    rows = [
        ("", "before", "after"),
        ("observations", f"{c['observations_before']}", f"{c['observations_after']}"),
        ("3D points", f"{c['points_before']}", f"{c['points_after']}"),
        ("reproj. error median px", f"{b.median:.3f}", f"{a.median:.3f}"),
        ("reproj. error max px", f"{b.max:.3f}", f"{a.max:.3f}"),
        ("behind camera", f"{b.behind_camera}", f"{a.behind_camera}"),
    ]
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    lines = [f"{r[0]:<{w0}}  {r[1]:>{w1}}  {r[2]:>10}" for r in rows]
    lines.append(
        f"removed: {c['removed_outliers']} outlier observations, {c['removed_points']} points "
        f"(sigma {result.sigma_px:.3f} px{', auto' if result.sigma_auto else ''}, estimator {result.estimator})"
    )
    if c.get("far_points"):
        lines.append(f"far points (below the triangulation angle): {c['far_points']}")
    if getattr(result, "refine", None):
        r = result.refine
        lines.append(f"refine: mean error of kept observations {r['error_px_before_ba']['mean']:.3f} -> "
                     f"{r['error_px_final']['mean']:.3f} px, {r['removed_by_rule']} more outliers, "
                     f"{r['observations_dropped_by_ba']} dropped by BA")
    lines.append("seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in t.items()))
    return "\n".join(lines)


def _estimator_flag_options(fn):
    """Add every estimator's own flags (colmap_linf.estimators.cli_options) to ``clean``."""
    from .estimators.cli_options import ESTIMATOR_FLAGS

    seen = {}
    for flags in ESTIMATOR_FLAGS.values():
        for flag, field, typ, help_text in flags:
            seen.setdefault(flag, (field, typ, help_text))
    for flag, (field, typ, help_text) in sorted(seen.items(), reverse=True):
        dest = "est_" + field
        if typ is bool:
            fn = click.option(flag, dest, is_flag=True, default=None, help=help_text)(fn)
        else:
            fn = click.option(flag, dest, type=typ, default=None, help=help_text)(fn)
    return fn


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="colmap-linf")
def cli():
    """Clean COLMAP sparse models with outlier-aware L1 / L-inf estimators.

    \b
    Example:
        colmap-linf clean sparse/0 -o sparse_clean
    """


@cli.command()
@click.argument("model_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(path_type=Path),
              help="Folder for the cleaned model (must not exist unless --overwrite).")
@click.option("--sigma", default="auto", show_default=True, callback=_sigma,
              help="Inlier threshold in pixels, or 'auto' (robust noise level x sqrt(4 log N)).")
@click.option("--estimator", default="l1", show_default=True, type=click.Choice(_estimator_names()),
              help="Estimator (see README).")
@click.option("--solver", default=None, type=click.Choice(_solver_names()),
              help="LP backend [default: the library default].")
@click.option("--min-track-length", default=2, show_default=True, type=click.IntRange(min=2),
              help="Delete points left with fewer observations.")
@click.option("--outlier-factor", default=0.25, show_default=True, type=click.FloatRange(min=0, min_open=True),
              help="Outlier when slack/depth > factor x sigma (paper: 1/4).")
@click.option("--depth-weighted", is_flag=True, help="Second L1 pass weighted by 1/depth (paper section 4.3).")
@click.option("--norm", default="inf", show_default=True, type=click.Choice(["inf", "1", "2"]),
              help="Residual norm of one observation (2: second-order cone programs).")
@click.option("--fix-cameras", is_flag=True, help="Triangulation only: keep every pose, re-estimate and clean points.")
@click.option("--min-tri-angle", default=0.5, show_default=True, type=click.FloatRange(min=0),
              help="Degrees; points with a smaller triangulation angle are kept out of the LP.")
@click.option("--far-points", default="keep", show_default=True, type=click.Choice(["keep", "drop"]),
              help="What happens to points below --min-tri-angle.")
@click.option("--refine", is_flag=True,
              help="Bundle-adjust the inliers afterwards (pycolmap), then re-apply the outlier rule once.")
@click.option("--refine-intrinsics", is_flag=True, help="With --refine: refine focal length and distortion too.")
@click.option("--time-limit", default=None, type=click.FloatRange(min=0, min_open=True),
              help="Seconds allowed per solver call.")
@click.option("--max-memory", default=None,
              help="Refuse models whose LP would need more memory, e.g. 8G [default: 80% of physical memory; "
                   "0 = no check].")
@click.option("--report", type=click.Path(dir_okay=False, path_type=Path),
              help="Write all figures and the removed observations to this JSON file.")
@click.option("--format", "fmt", type=click.Choice(["bin", "txt"]), default=None,
              help="Output format [default: the input's].")
@click.option("--overwrite", is_flag=True, help="Replace an existing output folder (after the new one is complete).")
@click.option("--plots", "plots_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write diagnostic plots (PNG) to this folder.")
@click.option("--export-ply", "ply_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write kept.ply and removed.ply (points with colours) to this folder.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout (nothing else).")
@click.option("-q", "--quiet", is_flag=True, help="Print nothing but errors.")
@click.option("-v", "--verbose", is_flag=True, help="Debug logging, and COLMAP's own log output.")
@click.option("--workers", type=click.IntRange(min=0), default=None,
              help="Solve the connected components on a local Dask cluster of N workers (0: one per core).")
@click.option("--scheduler", default=None, help="Solve the components on the Dask cluster at this address.")
@_estimator_flag_options
def clean(model_dir, out_dir, sigma, estimator, solver, min_track_length, outlier_factor, depth_weighted, norm,
          min_tri_angle, far_points, refine, refine_intrinsics, time_limit, max_memory, report, fmt, overwrite,
          plots_dir, ply_dir, as_json, quiet, verbose, workers, scheduler, fix_cameras, **estimator_flags):
    """Clean the COLMAP model in MODEL_DIR and write it to OUT_DIR.

    Camera rotations and 2D tracks are kept; camera translations and 3D points
    are re-estimated with an outlier-aware convex estimator, observations it
    marks as outliers are removed, and the model is written in the input's
    coordinate frame with the same ids.

    \b
    Example:
        colmap-linf clean sample_scenes/synthetic_outliers/sparse -o out --report out.json
        colmap-linf clean sparse/0 -o sparse_clean --sigma 2 --depth-weighted
    """
    from .cleaning import CleanOptions, clean_model
    from .estimators.cli_options import estimator_options_from_flags
    from .parallel import make_executor

    configure(-1 if (quiet or as_json) else (1 if verbose else 0))
    try:
        opts = CleanOptions(
            sigma=sigma, estimator=estimator, min_track_length=min_track_length,
            outlier_factor=outlier_factor, depth_weighted=depth_weighted, norm=norm,
            min_triangulation_angle=min_tri_angle, far_points=far_points, time_limit=time_limit,
            quiet_colmap=not verbose, refine=refine or refine_intrinsics, refine_intrinsics=refine_intrinsics,
            max_memory=max_memory,
        )
        if solver:
            opts.solver = solver
        opts.fix_cameras = fix_cameras
        opts.estimator_options = estimator_options_from_flags(
            estimator, {k[len("est_"):]: v for k, v in estimator_flags.items()})
        if report is not None and Path(model_dir).resolve() in report.resolve().parents:
            raise InputError(f"the report {str(report)!r} is inside the input folder: write it elsewhere")
        cli_view.check_output_dirs(plots_dir, ply_dir)
        with make_executor(workers, scheduler) as opts.executor, cli_view.cli_progress(not (quiet or as_json), verbose):
            result = run_interruptible(clean_model, model_dir, out_dir, opts, fmt=fmt, overwrite=overwrite)
            extras = cli_view.clean_extras(result, model_dir, plots_dir, ply_dir, quiet_colmap=not verbose)
    except ColmapLinfError as exc:
        raise click.ClickException(str(exc)) from None
    except KeyboardInterrupt:
        raise click.ClickException("interrupted: nothing was written") from None
    except MemoryError:
        raise click.ClickException("out of memory: nothing was written; lower --max-memory to be refused early, "
                                   "or use --fix-cameras") from None
    except Exception as exc:  # a bug: still one line and no output, unless --verbose asks for the traceback
        if verbose:
            raise
        raise click.ClickException(f"internal error ({type(exc).__name__}: {exc}); nothing was written; "
                                   f"rerun with -v for the traceback") from None
    data = result.report()
    data["input"] = str(model_dir)
    data["output"] = str(out_dir)
    data.update(extras)
    if report is not None:  # atomically: a complete report or none
        report.parent.mkdir(parents=True, exist_ok=True)
        tmp = report.with_name(f".{report.name}.tmp-{os.getpid()}")
        try:
            tmp.write_text(json.dumps(data, indent=1))
            os.replace(tmp, report)
        finally:
            tmp.unlink(missing_ok=True)
    if as_json:
        click.echo(json.dumps(data))
    elif not quiet:
        cli_view.print_clean_summary(result)
    logger.debug("wrote %s", out_dir)


from . import cli_view  # noqa: E402  (the view and inspect commands, rich output)

cli_view.register(cli)


def main(argv=None):
    """Console-script entry point."""
    try:
        cli.main(args=argv, prog_name="colmap-linf", standalone_mode=True)
    except SystemExit as exc:
        sys.exit(exc.code)


from .cli_bench import bench  # noqa: E402  (colmap-linf bench: the benchmark programs)
from .cli_dask import register as _register_dask  # noqa: E402  (clean-many, clean-partitioned)

cli.add_command(bench)
_register_dask(cli)

if __name__ == "__main__":
    main()
