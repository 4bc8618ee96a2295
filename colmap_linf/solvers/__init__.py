"""LP solver backends behind one contract; ``get_backend(name)`` picks one."""

from __future__ import annotations

from .. import progress
from ..errors import InputError, SolverError
from .base import BackendCapabilities, SolverBackend, SolverOptions, SolverResult, SolverStatus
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
        hint = {"fast": "scipy", "highs": "highspy", "clarabel": "clarabel"}.get(name, name)
        raise InputError(f"solver {name!r} is not installed (pip install {hint})")
    return backend


def solve_or_raise(backend: SolverBackend, lp, options: SolverOptions, what: str = "LP") -> SolverResult:
    """Solve and raise :class:`SolverError` with a clear message unless optimal."""
    return _checked(backend.solve(lp, options), backend.name, lp, what)


def solve_decision(backend: SolverBackend, lp, options: SolverOptions, what: str = "LP") -> SolverResult:
    """:func:`solve_or_raise` with ``options.objective_target``: also accepts the fast solver's decisions
    (``BELOW_TARGET`` / ``ABOVE_TARGET``); other backends return the optimum."""
    return _checked(backend.solve(lp, options), backend.name, lp, what, decided=True)


def _checked(result: SolverResult, name: str, program, what: str, decided: bool = False) -> SolverResult:
    """Report the solve as a progress step; raise :class:`SolverError` unless optimal (or decided)."""
    progress.step(f"{what} ({result.backend or name}, {result.iterations} iterations)")  # the backend that solved it
    if not (result.status.decided if decided else result.status.ok):
        raise SolverError(
            f"{name} could not solve the {what} ({program.num_variables} variables, "
            f"{program.num_constraints} constraints): {result.status.value} ({result.message})",
            status=result.status,
        )
    return result


__all__ = [
    "BACKENDS",
    "BackendCapabilities",
    "ClarabelBackend",
    "FastIPMBackend",
    "HighsBackend",
    "SolverBackend",
    "SolverOptions",
    "SolverResult",
    "SolverStatus",
    "get_backend",
    "solve_decision",
    "solve_or_raise",
]


def solve_program(backend: SolverBackend, program, options: SolverOptions, what: str = "program") -> SolverResult:
    """Solve an LP with ``backend``, or a cone program (SOC / QP) with Clarabel; raise unless optimal.

    A cone program goes to ``backend`` if it declares ``capabilities.cone_programs``, else to Clarabel
    (a dependency of the package; HiGHS has no second-order cones); linear cone programs go to ``backend``.
    """
    from ..problem.cone import ConeProgram

    if isinstance(program, ConeProgram):
        if program.is_linear:
            return solve_or_raise(backend, program.as_lp(), options, what)
        cone = backend if backend.capabilities.cone_programs else ClarabelBackend()
        return _checked(cone.solve_cone(program, options), cone.name, program, what)
    return solve_or_raise(backend, program, options, what)


__all__ += ["solve_program"]
