"""LP solver backends behind one contract; ``get_backend(name)`` picks one."""

from __future__ import annotations

from ..errors import InputError, SolverError
from .base import SolverBackend, SolverOptions, SolverResult, SolverStatus
from .clarabel_backend import ClarabelBackend
from .fast_ipm import FastIPMBackend
from .highs_backend import HighsBackend

BACKENDS: dict[str, type[SolverBackend]] = {
    "clarabel": ClarabelBackend,
    "highs": HighsBackend,
    "fast": FastIPMBackend,
}


def get_backend(name: str) -> SolverBackend:
    """Return an instance of the named backend (``clarabel``, ``highs`` or ``fast``)."""
    try:
        backend = BACKENDS[name]()
    except KeyError:
        raise InputError(f"unknown solver {name!r}; choose one of {', '.join(BACKENDS)}") from None
    if not backend.available():
        raise InputError(f"solver {name!r} is not installed (pip install {name})")
    return backend


def solve_or_raise(backend: SolverBackend, lp, options: SolverOptions, what: str = "LP") -> SolverResult:
    """Solve and raise :class:`SolverError` with a clear message unless optimal."""
    result = backend.solve(lp, options)
    if not result.status.ok:
        raise SolverError(
            f"{backend.name} could not solve the {what} ({lp.num_variables} variables, "
            f"{lp.num_constraints} constraints): {result.status.value} ({result.message})",
            status=result.status,
        )
    return result


__all__ = [
    "BACKENDS",
    "ClarabelBackend",
    "FastIPMBackend",
    "HighsBackend",
    "SolverBackend",
    "SolverOptions",
    "SolverResult",
    "SolverStatus",
    "get_backend",
    "solve_or_raise",
]
