"""colmap-linf: outlier-aware L1/L-inf cleaning of COLMAP sparse models."""

from .errors import ColmapLinfError, InputError, SolverError

__version__ = "0.1.0"

_LAZY = {"CleanOptions": "options", "CleanResult": "options", "ReprojectionStats": "options",
         "RemovalReason": "options", "clean": "clean", "clean_model": "clean"}


def __getattr__(name):
    """The cleaning API on first use: ``import colmap_linf`` (and ``colmap-linf --help``) stays light.

    :mod:`colmap_linf.pipeline` pulls in numpy, scipy and every estimator;
    the command line imports it only inside the commands that clean.
    """
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f".pipeline.{_LAZY[name]}", __name__), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "CleanOptions",
    "CleanResult",
    "ColmapLinfError",
    "InputError",
    "RemovalReason",
    "ReprojectionStats",
    "SolverError",
    "clean",
    "clean_model",
    "__version__",
]
