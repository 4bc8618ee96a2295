"""The solver backend contract: a name, declared capabilities, a lazy import, and ``solve(lp, options)``.

Callers ask a backend what it can do (:class:`BackendCapabilities`), never which one it is.
"""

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
    # a decision against SolverOptions.objective_target (fast solver), not an optimum:
    BELOW_TARGET = "below_target"  # x is primal feasible with c.x <= target
    ABOVE_TARGET = "above_target"  # SolverResult.dual_bound (a dual feasible point's objective) > target

    @property
    def ok(self) -> bool:
        return self in (SolverStatus.OPTIMAL, SolverStatus.ALMOST_OPTIMAL)

    @property
    def decided(self) -> bool:
        """Optimal, or the question 'optimum <= objective_target?' answered with a certificate."""
        return self.ok or self in (SolverStatus.BELOW_TARGET, SolverStatus.ABOVE_TARGET)


@dataclass
class SolverOptions:
    """Options every backend understands."""

    time_limit: float | None = None  # seconds; None = no limit
    tolerance: float = 1e-8  # relative feasibility / optimality gap target
    max_iterations: int = 200  # interior-point iterations
    verbose: bool = False  # let the backend print its own log
    initial_x: np.ndarray | None = None  # warm-start hint (primal x); backends without warm starts ignore it
    # fast solver only (others solve to optimality): stop as soon as either a primal feasible x with
    # c.x <= objective_target is in hand (BELOW_TARGET) or a dual feasible point whose objective exceeds the
    # target by 10 tolerance (1 + |bound|) (ABOVE_TARGET, the bound in SolverResult.dual_bound); without a
    # decision at the iteration limit it returns that status (x None) instead of falling back to Clarabel
    objective_target: float | None = None
    # fast solver only: fall back to Clarabel when a solve to optimality does not converge; False returns that
    # status, with the last iterate as x when it is primal feasible (else None), for the caller to choose (linf's
    # Dinkelbach steps). The other backends have no fallback; an LP fast does not recognise still goes to Clarabel
    fallback: bool = True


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
    dual_bound: float | None = None  # certified lower bound on the optimum (ABOVE_TARGET), else None


@dataclass(frozen=True)
class BackendCapabilities:
    """What a backend can do beyond ``solve(lp, options)`` to optimality; every flag defaults to False."""

    # exploits the block structure of the L1-slack LP (problem.build_slack_lp); other programs it hands to
    # Clarabel, so callers send those to Clarabel directly
    slack_lp_structure: bool = False
    # honours SolverOptions.objective_target: stops at a decision (BELOW_TARGET / ABOVE_TARGET), and without
    # one returns the iteration limit instead of an optimum
    objective_target: bool = False
    warm_start: bool = False  # uses SolverOptions.initial_x
    cone_programs: bool = False  # solves a ConeProgram (second-order cones, quadratic objective): solve_cone
    threads: bool = False  # independent programs on several threads at once are faster (measured) and safe


class SolverBackend:
    """A backend: subclasses set ``name`` and ``capabilities`` and implement ``_solve``."""

    name = "base"
    capabilities = BackendCapabilities()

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
