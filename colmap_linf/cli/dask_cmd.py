"""The Dask commands of ``colmap-linf``: ``clean-many`` and ``clean-partitioned``.

Each command parses (the options shared with ``clean`` come from
:mod:`.options`), calls one library function in
:func:`~colmap_linf.interrupt.run_interruptible` (Ctrl-C and SIGTERM: exit
130 / 143, one line saying what was written), maps errors to one line on
stderr and a non-zero exit (:mod:`.errors`). Without ``--workers`` or
``--scheduler`` both run on a local cluster with one worker per core.
"""

from __future__ import annotations

from pathlib import Path

import click

from .. import interrupt
from ..log import configure
from . import output
from .errors import one_line_errors
from .options import build_clean_options, clean_options, format_option, output_option, report_option
from .output import clean_summary, log_level, print_summary


@click.command("clean-many")
@click.argument("input_glob", nargs=-1, required=True)
@click.option("-o", "--output", "out_root", required=True, type=click.Path(file_okay=False, path_type=Path),
              help="Root folder: OUT_ROOT/<name>/sparse, OUT_ROOT/<name>/report.json, OUT_ROOT/summary.{json,md}.")
@clean_options("clean-many")
def clean_many_command(input_glob, out_root, **kw):
    """Clean every model folder matching INPUT_GLOB, one Dask task per model.

    Quote the glob so that the shell does not expand it. One model that cannot
    be cleaned is reported (in the summary and its report.json) and does not
    stop the others; the exit status is 1 if any model failed. The options are
    those of ``clean`` (an option the chosen estimator does not use is refused).

    \b
    Example:
        colmap-linf clean-many 'captures/*/sparse/0' -o cleaned --workers 4
        colmap-linf clean-many 'captures/*/sparse/0' -o cleaned --scheduler tcp://10.0.0.5:8786
    """
    from .. import parallel
    from ..colmap_io import load_native
    from ..pipeline.batch import clean_many, plan, summary_table

    configure(log_level(kw["quiet"], kw["verbose"]))
    interrupt.reset()
    with one_line_errors():
        opts = build_clean_options(**kw)
        jobs = plan(list(input_glob), out_root)  # fail on an empty glob before a cluster starts
        for job in jobs:
            interrupt.plan(f"{job.name}'s model", job.output)
            interrupt.plan(f"{job.name}'s report", job.report)
        interrupt.plan("the summary", Path(out_root) / "summary.json")
        with parallel.make_executor(kw["workers"], kw["scheduler"], serial_if_unset=False) as executor:
            result = interrupt.run_interruptible(clean_many, list(input_glob), out_root, opts, executor=executor,
                                                 overwrite=kw["overwrite"], load_native=load_native)
    if not kw["quiet"]:
        click.echo(summary_table(result.rows))
    for row in result.failed:
        click.echo(f"Error: {row['name']}: {row.get('error', 'failed')}", err=True)
    if result.failed:
        raise SystemExit(1)


@click.command("clean-partitioned")
@click.argument("model_dir", type=click.Path(file_okay=False, path_type=Path))
@output_option()
@click.option("--max-frames", default=40, show_default=True, type=click.IntRange(min=2),
              help="Frames per cluster before the overlap is added.")
@click.option("--overlap", default=0.25, show_default=True, type=click.FloatRange(0, 1),
              help="Each cluster grows by this fraction of its frames.")
@click.option("--merge-rule", default="track", show_default=True, type=click.Choice(["track", "any", "all"]),
              help="How the clusters' outlier decisions are merged (see docs).")
@click.option("--final-pass", default="ba", show_default=True, type=click.Choice(["ba", "lp", "none"]),
              help="One pass on the merged model: bundle adjustment, one L1 LP, or none.")
@report_option("Write all figures to this JSON file.")
@format_option()
@clean_options("clean-partitioned")
def clean_partitioned_command(model_dir, out_dir, max_frames, overlap, merge_rule, final_pass, report, fmt, **kw):
    """Clean MODEL_DIR cluster by cluster (overlapping frame clusters as Dask tasks), merge, one final pass.

    For models whose single LP does not fit one machine. Without --workers or
    --scheduler the clusters run on a local cluster with one worker per core.

    \b
    Example:
        colmap-linf clean-partitioned city/sparse/0 -o city_clean --max-frames 60 --scheduler tcp://10.0.0.5:8786
    """
    from .. import parallel
    from ..colmap_io import load_native
    from ..pipeline.partition import PartitionOptions

    configure(log_level(kw["quiet"], kw["verbose"]))
    interrupt.reset()
    with one_line_errors():
        opts = build_clean_options(**kw)
        popts = PartitionOptions(max_frames=max_frames, overlap=overlap, merge_rule=merge_rule, final_pass=final_pass)
        output.check_report_path(report, model_dir)
        interrupt.plan("the cleaned model", out_dir)
        if report is not None:
            interrupt.plan("the report", report)
        with parallel.make_executor(kw["workers"], kw["scheduler"], serial_if_unset=False) as executor:
            result = interrupt.run_interruptible(clean_partitioned_and_write, model_dir, out_dir, report, opts,
                                                 popts, executor, fmt=fmt, overwrite=kw["overwrite"],
                                                 load_native=load_native)
    if not kw["quiet"]:
        print_summary(clean_summary(result, "clean-partitioned"))


def clean_partitioned_and_write(model_dir, out_dir, report, opts, popts, executor, fmt: str | None,
                                overwrite: bool):
    """Clean the model partitioned, write it and the report; the result."""
    from ..pipeline.partition import clean_partitioned_model

    result = clean_partitioned_model(model_dir, out_dir, opts, popts, fmt=fmt, overwrite=overwrite,
                                     executor=executor)
    data = result.report()
    data.update(input=str(model_dir), output=str(out_dir))
    if report is not None:
        output.write_report(report, data)
    return result
