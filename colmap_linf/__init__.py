"""colmap-linf: outlier-aware L1/L-inf cleaning of COLMAP sparse models."""

from .errors import ColmapLinfError, InputError, SolverError

__version__ = "0.1.0"

_LAZY = {"CleanOptions", "CleanResult", "ReprojectionStats", "clean", "clean_model"}


def __getattr__(name):
    """The cleaning API on first use: ``import colmap_linf`` (and ``colmap-linf --help``) stays light.

    :mod:`colmap_linf.cleaning` pulls in numpy, scipy and every estimator;
    the command line imports it only inside the commands that clean.
    """
    if name in _LAZY:
        from . import cleaning

        return getattr(cleaning, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

__all__ = [
    "CleanOptions",
    "CleanResult",
    "ColmapLinfError",
    "InputError",
    "ReprojectionStats",
    "SolverError",
    "clean",
    "clean_model",
    "__version__",
]
