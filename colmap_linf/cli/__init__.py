"""The ``colmap-linf`` command line: each command parses, calls one library function, maps errors.

One module per command (:mod:`.clean_cmd`, :mod:`.dask_cmd` with
``clean-many`` and ``clean-partitioned``, :mod:`.inspect_cmd`,
:mod:`.view_cmd`, :mod:`.bench_cmd`) over one set of options
(:mod:`.options`), one mapping of errors (:mod:`.errors`) and one output
module (:mod:`.output`: summary, progress display, JSON report). Building the
commands imports nothing heavy: the library is imported when a command runs.
"""

from __future__ import annotations

import sys

import click

from .. import __version__
from .bench_cmd import bench
from .clean_cmd import clean
from .dask_cmd import clean_many_command, clean_partitioned_command
from .inspect_cmd import inspect_command
from .teardown import fast_exit
from .view_cmd import view_command


@click.group(context_settings={"help_option_names": ["-h", "--help"]})
@click.version_option(__version__, prog_name="colmap-linf")
def cli():
    """Clean COLMAP sparse models with outlier-aware L1 / L-inf estimators.

    \b
    Example:
        colmap-linf clean sparse/0 -o sparse_clean
    """


for _command in (clean, view_command, inspect_command, bench, clean_many_command, clean_partitioned_command):
    cli.add_command(_command)


def main(argv=None):
    """Console-script entry point (``colmap-linf``, ``python -m colmap_linf.cli``).

    Run as a program (``argv`` None), a command that leaves nothing to shut
    down (``clean``, serial) ends the process without the interpreter's
    teardown, with the same status (:mod:`.teardown`). Fixes glibc's
    allocator thresholds first (:func:`colmap_linf.memory.reuse_freed_memory`).
    """
    from ..memory import reuse_freed_memory

    reuse_freed_memory()  # glibc's thresholds for the solver's arrays (colmap_linf.memory)
    try:
        cli.main(args=argv, prog_name="colmap-linf", standalone_mode=True)
        code = 0
    except SystemExit as exc:
        code = exc.code
    if argv is None:
        fast_exit(code)
    sys.exit(code)
