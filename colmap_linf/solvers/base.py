"""The solver backend contract: a name, a lazy import, and ``solve(lp, options)``."""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from ..problem.lp import LinearProgram


class SolverStatus(enum.Enum):
    """One status set for every backend; each backend maps its own codes here."""

    OPTIMAL = "optimal"
    ALMOST_OPTIMAL = "almost_optimal"  # converged to reduced tolerances
    INFEASIBLE = "infeasible"
    UNBOUNDED = "unbounded"
    TIME_LIMIT = "time_limit"
    ITERATION_LIMIT = "iteration_limit"
    NUMERICAL_ERROR = "numerical_error"
    UNKNOWN = "unknown"

    @property
    def ok(self) -> bool:
        return self in (SolverStatus.OPTIMAL, SolverStatus.ALMOST_OPTIMAL)


@dataclass
class SolverOptions:
    """Options every backend understands."""

    time_limit: float | None = None  # seconds; None = no limit
    tolerance: float = 1e-8  # relative feasibility / optimality gap target
    max_iterations: int = 200  # interior-point iterations
    verbose: bool = False  # let the backend print its own log
    initial_x: np.ndarray | None = None  # warm-start hint (primal x); backends without warm starts ignore it


@dataclass
class SolverResult:
    """What a backend returns: the point, its objective and a mapped status."""

    x: np.ndarray | None
    objective: float
    status: SolverStatus
    backend: str
    iterations: int = 0
    seconds: float = 0.0
    message: str = ""


class SolverBackend:
    """A backend: subclasses set ``name`` and implement ``_solve``."""

    name = "base"

    def available(self) -> bool:
        try:
            self._import()
            return True
        except ImportError:
            return False

    def _import(self):  # pragma: no cover - overridden
        raise NotImplementedError

    def solve(self, lp: LinearProgram, options: SolverOptions | None = None) -> SolverResult:
        return self._solve(lp, options or SolverOptions())

    def _solve(self, lp: LinearProgram, options: SolverOptions) -> SolverResult:  # pragma: no cover
        raise NotImplementedError
