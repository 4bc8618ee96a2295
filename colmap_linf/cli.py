"""The ``colmap-linf`` command line: each command parses, calls one library function, maps errors."""

from __future__ import annotations

import json
import os
import signal
import sys
from pathlib import Path

import click

from . import __version__, interrupt
from .cli_options import build_clean_options, clean_options
from .errors import ColmapLinfError, InputError
from .interrupt import run_interruptible
from .log import configure, logger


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
    lines.append(result.removal_line())
    if c.get("far_points"):
        lines.append(f"far points (below the triangulation angle): {c['far_points']}")
    if getattr(result, "refine", None):
        r = result.refine
        lines.append(f"refine: mean error of kept observations {r['error_px_before_ba']['mean']:.3f} -> "
                     f"{r['error_px_final']['mean']:.3f} px, {r['removed_by_rule']} more outliers, "
                     f"{r['observations_dropped_by_ba']} dropped by BA")
    lines.append("seconds: " + ", ".join(f"{k} {v:.2f}" for k, v in t.items()))
    return "\n".join(lines)


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="colmap-linf")
def cli():
    """Clean COLMAP sparse models with outlier-aware L1 / L-inf estimators.

    \b
    Example:
        colmap-linf clean sparse/0 -o sparse_clean
    """


def interrupted_exit(signum: int = signal.SIGINT):
    """A KeyboardInterrupt outside the worker thread: say what exists, exit 128 + signal."""
    click.echo(f"Error: interrupted: {interrupt.outputs_summary()}", err=True)
    raise SystemExit(128 + signum)


def written_suffix() -> str:
    """For an error after some output was committed: what exists (empty if nothing)."""
    summary = interrupt.outputs_summary()
    return "" if summary == "nothing was written" else f" ({summary})"


def write_report(report: Path, data: dict) -> None:
    """The JSON report, atomically (complete or absent, also on a signal)."""
    interrupt.write_text_atomic(report, json.dumps(data, indent=1))


def check_report_path(report, model_dir) -> None:
    if report is not None and Path(model_dir).resolve() in Path(report).resolve().parents:
        raise InputError(f"the report {str(report)!r} is inside the input folder: write it elsewhere")


@cli.command()
@click.argument("model_dir", type=click.Path(file_okay=False, path_type=Path))
@click.option("-o", "--output", "out_dir", required=True, type=click.Path(path_type=Path),
              help="Folder for the cleaned model (must not exist unless --overwrite).")
@click.option("--report", type=click.Path(dir_okay=False, path_type=Path),
              help="Write all figures and the removed observations to this JSON file.")
@click.option("--format", "fmt", type=click.Choice(["bin", "txt"]), default=None,
              help="Output format [default: the input's].")
@click.option("--plots", "plots_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write diagnostic plots (PNG) to this folder.")
@click.option("--export-ply", "ply_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write kept.ply and removed.ply (points with colours) to this folder.")
@click.option("--json", "as_json", is_flag=True, help="Print the report as JSON on stdout (nothing else).")
@clean_options("clean")
def clean(model_dir, out_dir, report, fmt, plots_dir, ply_dir, as_json, **kw):
    """Clean the COLMAP model in MODEL_DIR and write it to OUT_DIR.

    Camera rotations and 2D tracks are kept; camera translations and 3D points
    are re-estimated with an outlier-aware convex estimator, observations it
    marks as outliers are removed, and the model is written in the input's
    coordinate frame with the same ids. An option the chosen estimator does
    not use is refused.

    \b
    Example:
        colmap-linf clean sample_scenes/synthetic_outliers/sparse -o out --report out.json
        colmap-linf clean sparse/0 -o sparse_clean --sigma 2 --depth-weighted
    """
    from .colmap_io import load_native
    from .parallel import make_executor
    from .pipeline.clean import clean_model

    global _exit_without_teardown
    # one process, no Dask cluster: nothing to shut down once the command is over (see main)
    _exit_without_teardown = kw["workers"] is None and not kw["scheduler"]
    quiet, verbose = kw["quiet"], kw["verbose"]
    configure(-1 if (quiet or as_json) else (1 if verbose else 0))
    interrupt.reset()

    def work(opts, executor):
        result = clean_model(model_dir, out_dir, opts, fmt=fmt, overwrite=kw["overwrite"], executor=executor)
        extras = cli_view.clean_extras(result, model_dir, plots_dir, ply_dir, quiet_colmap=not verbose)
        data = result.report()
        data["input"] = str(model_dir)
        data["output"] = str(out_dir)
        data.update(extras)
        if report is not None:
            write_report(report, data)
        return result, data

    try:
        opts = build_clean_options(**kw)
        check_report_path(report, model_dir)
        cli_view.check_output_dirs(plots_dir, ply_dir)
        for label, path in (("the cleaned model", out_dir), ("the report", report), ("the plots", plots_dir),
                            ("the PLY files", ply_dir)):
            if path is not None:
                interrupt.plan(label, path)
        with make_executor(kw["workers"], kw["scheduler"]) as executor, \
                cli_view.cli_progress(not (quiet or as_json), verbose):
            result, data = run_interruptible(work, opts, executor, load_native=load_native)
    except ColmapLinfError as exc:
        raise click.ClickException(f"{exc}{written_suffix()}") from None
    except KeyboardInterrupt:
        interrupted_exit()
    except MemoryError:
        raise click.ClickException(f"out of memory: {interrupt.outputs_summary()}; lower --max-memory to be "
                                   f"refused early, or use --fix-cameras") from None
    except Exception as exc:  # a bug: still one line and no output, unless --verbose asks for the traceback
        if verbose:
            raise
        raise click.ClickException(f"internal error ({type(exc).__name__}: {exc}); "
                                   f"{interrupt.outputs_summary()}; rerun with -v for the traceback") from None
    if as_json:
        click.echo(json.dumps(data))
    elif not quiet:
        cli_view.print_clean_summary(result)
    logger.debug("wrote %s", out_dir)


from . import cli_view  # noqa: E402  (the view and inspect commands, rich output)

cli_view.register(cli)


_exit_without_teardown = False  # set by a command that leaves nothing to shut down (clean, serial)


def _exit_code(code) -> int:
    """What ``sys.exit(code)`` would make the exit status (a message is printed to stderr, as it does)."""
    if code is None:
        return 0
    if isinstance(code, int):
        return code & 0xFF
    print(code, file=sys.stderr)
    return 1


def main(argv=None):
    """Console-script entry point.

    After ``clean`` (one process, serial) the interpreter's teardown is
    skipped: stdout, stderr and the log are flushed, then ``os._exit`` with
    the same status. Freeing the model, the solver's arrays and numba's
    compiled kernels one object at a time cost 0.3-0.6 s per run, more than
    the bundle adjustment of a small model (docs/fast_solver.md,
    "Start-up"). Everything the command writes is complete and renamed into
    place before it returns. Only when run as a program (``argv`` None: the
    console script, ``python -m colmap_linf.cli``); ``COLMAP_LINF_FAST_EXIT=0``
    switches it off.
    """
    try:
        cli.main(args=argv, prog_name="colmap-linf", standalone_mode=True)
        code = 0
    except SystemExit as exc:
        code = exc.code
    if argv is None and _exit_without_teardown and os.environ.get("COLMAP_LINF_FAST_EXIT", "1") != "0":
        import logging

        status = _exit_code(code)
        logging.shutdown()
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError):  # a closed pipe: nothing more to say
                pass
        os._exit(status)
    sys.exit(code)


from .cli_bench import bench  # noqa: E402  (colmap-linf bench: the benchmark programs)
from .cli_dask import register as _register_dask  # noqa: E402  (clean-many, clean-partitioned)

cli.add_command(bench)
_register_dask(cli)

if __name__ == "__main__":
    main()
