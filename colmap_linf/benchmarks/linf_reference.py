"""A reference L-inf solver: bisection over LP feasibility problems (Kahl 2005; Dalalyan & Keriven, section 3).

The paper: Dalalyan & Keriven, "Robust estimation for an inverse problem arising in multiview geometry",
J. Math. Imaging Vision.

``min_theta max_p ||r_p(theta)||_inf / scale_p`` on a residual model, solved
by bisection on gamma: gamma is feasible when the L1-slack LP with
``sigma_p = gamma * scale_p`` (and depths >= 1) has zero optimal slack.
Every LP solution also gives an upper bound (its actual max error), which
tightens the bracket. Used to check ``prox`` and as the bisection baseline
of ``scripts/bench_linf_solvers.py``; the project's ``linf`` estimator
(another branch) is the production version.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..problem import ResidualModel, build_slack_lp


@dataclass
class BisectionResult:
    theta: np.ndarray  # the best feasible point found
    upper: float  # its max error (scaled units): an upper bound of the optimum
    lower: float  # a certified lower bound (an infeasible gamma)
    lps: int  # LPs solved
    seconds: float
    history: list = field(default_factory=list)  # (gamma, feasible, max error at the LP solution)


def max_scaled_error(model: ResidualModel, theta: np.ndarray, scale: np.ndarray) -> float:
    """max_p ||r_p||_inf / scale_p, inf if a depth is not positive."""
    if np.any(model.depths(theta) <= 0):
        return float("inf")
    return float(np.max(np.abs(model.residuals(theta)).max(axis=1) / scale))


def linf_bisection(model: ResidualModel, scale: np.ndarray, backend, solver_options=None, upper: float | None = None,
                   rel_tol: float = 1e-4, max_lps: int = 60, feas_tol: float = 1e-5) -> BisectionResult:
    """Bisection on gamma over the feasibility LPs; stops when (hi - lo) <= rel_tol * hi.

    gamma counts as feasible when the LP's solution has max error within
    ``feas_tol`` (relative) of gamma; otherwise it is a lower bound.
    """
    from ..solvers import SolverOptions, solve_or_raise

    t0 = time.perf_counter()
    so = solver_options or SolverOptions()
    scale = np.asarray(scale, float)
    lo, hi, best, hist, n = 0.0, np.inf, None, [], 0

    def feasible(gamma):
        nonlocal hi, best, n
        lp = build_slack_lp(model, gamma * scale, None, norm="inf", min_depth=1.0)
        res = solve_or_raise(backend, lp, so, what="L-inf feasibility LP")
        n += 1
        theta = res.x[lp.info["theta"]]
        err = max_scaled_error(model, theta, scale)
        if err < hi:
            hi, best = err, theta
        ok = err <= gamma * (1 + feas_tol)  # the LP's point meets gamma (to the IPM's tolerance)
        hist.append((float(gamma), bool(ok), err))
        return ok

    gamma = upper if upper is not None else 1.0
    while not feasible(gamma):  # find a feasible gamma (upper bound)
        lo = gamma
        gamma *= 4.0
        if n >= max_lps:
            break
    while n < max_lps and hi - lo > rel_tol * hi:
        gamma = 0.5 * (lo + hi)
        if not feasible(gamma):
            lo = gamma
    return BisectionResult(best, float(hi), float(lo), n, time.perf_counter() - t0, hist)
