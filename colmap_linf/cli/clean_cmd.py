"""``colmap-linf clean MODEL_DIR -o OUT_DIR``: clean one model (serial, or its components as Dask tasks).

Parses (the options shared with ``clean-many`` and ``clean-partitioned``
come from :mod:`.options`), calls :func:`colmap_linf.pipeline.clean.clean_model` in
:func:`~colmap_linf.interrupt.run_interruptible` (Ctrl-C and SIGTERM: exit
130 / 143, one line saying what was written), writes the extras and the
report, prints the summary; errors are one line (:mod:`.errors`).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import click

from .. import interrupt
from ..log import configure, logger
from . import output
from .errors import one_line_errors
from .extras import check_output_dirs, clean_extras
from .options import (
    build_clean_options,
    clean_options,
    format_option,
    json_option,
    output_option,
    report_option,
)
from .output import clean_summary, cli_progress, log_level, print_summary
from .teardown import allow_fast_exit


@dataclass(frozen=True)
class CleanOutputs:
    """Where ``clean`` writes: the model, and if asked the report, the plots and the PLY files."""

    model: Path
    report: Path | None = None
    plots: Path | None = None
    ply: Path | None = None

    def check(self, model_dir) -> None:
        """Refuse, before any work, a report inside the input or an extras folder that cannot be created."""
        output.check_report_path(self.report, model_dir)
        check_output_dirs(self.plots, self.ply)

    def plan(self) -> None:
        """Announce each output, so that an interruption can say which exist (:mod:`colmap_linf.interrupt`)."""
        for label, path in (("the cleaned model", self.model), ("the report", self.report),
                            ("the plots", self.plots), ("the PLY files", self.ply)):
            if path is not None:
                interrupt.plan(label, path)


@click.command()
@click.argument("model_dir", type=click.Path(file_okay=False, path_type=Path))
@output_option()
@report_option("Write all figures and the removed observations to this JSON file.")
@format_option()
@click.option("--plots", "plots_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write diagnostic plots (PNG) to this folder.")
@click.option("--export-ply", "ply_dir", type=click.Path(file_okay=False, path_type=Path),
              help="Write kept.ply and removed.ply (points with colours) to this folder.")
@json_option("the report")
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
    from .. import parallel
    from ..colmap_io import load_native

    # one process, no Dask cluster: nothing to shut down once the command is over (see main)
    allow_fast_exit(kw["workers"] is None and not kw["scheduler"])
    quiet, verbose = kw["quiet"], kw["verbose"]
    configure(log_level(quiet or as_json, verbose))
    interrupt.reset()
    outputs = CleanOutputs(out_dir, report, plots_dir, ply_dir)
    with one_line_errors(bugs=True, verbose=verbose):
        # the pipeline (numpy, scipy and the estimators) is imported here, in the main thread, and not first in
        # the worker that runs it: the imports' long-lived objects then sit in the main thread's malloc arena,
        # not among the solver's temporaries in the worker's, which malloc_trim can then give back
        # (colmap_linf/memory.py; 1M observations, scripts/bench_speed.py: peak RSS 2,066 -> 1,890 MB)
        from ..pipeline import clean as _pipeline  # noqa: F401

        opts = build_clean_options(**kw)
        outputs.check(model_dir)
        outputs.plan()
        with parallel.make_executor(kw["workers"], kw["scheduler"]) as executor, \
                cli_progress(not (quiet or as_json), verbose):
            result, data = interrupt.run_interruptible(clean_and_write, model_dir, outputs, opts, executor,
                                                       fmt=fmt, overwrite=kw["overwrite"], load_native=load_native)
    if as_json:
        click.echo(json.dumps(data))
    elif not quiet:
        print_summary(clean_summary(result))
    logger.debug("wrote %s", out_dir)


def clean_and_write(model_dir, outputs: CleanOutputs, opts, executor, fmt: str | None, overwrite: bool):
    """Clean the model, write the extras and the report; the result and the report's data."""
    from ..pipeline.clean import clean_model

    result = clean_model(model_dir, outputs.model, opts, fmt=fmt, overwrite=overwrite, executor=executor)
    extras = clean_extras(result, model_dir, outputs.plots, outputs.ply, quiet_colmap=opts.quiet_colmap)
    data = result.report()
    data["input"] = str(model_dir)
    data["output"] = str(outputs.model)
    data.update(extras)
    if outputs.report is not None:
        output.write_report(outputs.report, data)
    return result, data
