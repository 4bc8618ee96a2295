"""colmap-linf: outlier-aware L1/L-inf cleaning of COLMAP sparse models."""

from .cleaning import CleanOptions, CleanResult, ReprojectionStats, clean, clean_model
from .errors import ColmapLinfError, InputError, SolverError

__version__ = "0.1.0"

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
