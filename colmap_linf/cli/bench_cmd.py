"""``colmap-linf bench NAME [ARGS]...``: run one benchmark program (the same code as ``scripts/bench_*.py``)."""

from __future__ import annotations

import importlib

import click

BENCHMARKS = {
    "import-vgg": "import_vgg",
    "dinosaur": "dinosaur",
    "injection": "injection",
    "real-models": "real_models",
    "maxcon": "hyperplane_fitting",
    "detection": "detection",
}


@click.command(context_settings={"ignore_unknown_options": True, "allow_extra_args": True,
                                 "help_option_names": ["-h", "--help"]})
@click.argument("name", type=click.Choice(sorted(BENCHMARKS)))
@click.argument("args", nargs=-1, type=click.UNPROCESSED)
def bench(name, args):
    """Run benchmark NAME; ARGS go to it (``colmap-linf bench NAME --help`` lists them).

    \b
    Example:
        colmap-linf bench dinosaur --out results
        colmap-linf bench injection --quick --out /tmp/bench
    """
    module = importlib.import_module(f"colmap_linf.benchmarks.{BENCHMARKS[name]}")
    module.main(list(args))
