"""``l1``: the outlier-aware L1/L-inf estimator of Dalalyan & Keriven [1]_, and the L1-slack program.

Problem (9) with one slack per observation shared by its two coordinates::

    min  sum_p w_p s_p
    s.t. |a_pl.theta + b_pl| <= sigma_p (c_p.theta + d_p) + s_p,   l = 1, 2
         c_p.theta + d_p >= 1,   s_p >= 0

Observation p is an outlier when ``s_p / (c_p.theta + d_p) > factor * sigma_p``
(the paper's rule, section 7.1, factor 1/4). Optionally a second pass with the
weights ``w_p = 1 / (c_p.theta_hat + d_p)`` (section 4.3). :func:`solve_slack_lp`
solves the program once; the other estimators build on it.

References
----------
.. [1] A. Dalalyan and R. Keriven, "Robust estimation for an inverse problem arising in multiview
   geometry", Journal of Mathematical Imaging and Vision 43(1), 10-23, 2012.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..log import logger
from ..memory import release_freed_memory
from ..problem import ResidualModel, build_slack_lp
from ..problem.feasibility import build_slack_program, numerator_norms
from ..solvers import SolverBackend, SolverOptions, SolverResult, solve_or_raise, solve_program
from .base import EstimateResult
from .options import L1Options

__all__ = ["L1Options", "SlackSolution", "estimate_l1", "minimal_slack", "outlier_mask", "solve_slack_lp"]


@dataclass(frozen=True)
class SlackSolution:
    """One solve of the L1-slack program (:func:`solve_slack_lp`)."""

    theta: np.ndarray  # (M,) the estimate
    slack: np.ndarray  # (N,) the exact minimal slacks at theta (:func:`minimal_slack`)
    depths: np.ndarray  # (N,) c_p.theta + d_p
    result: SolverResult  # the solver's report


def outlier_mask(slack: np.ndarray, depths: np.ndarray, sigma: np.ndarray, factor: float) -> np.ndarray:
    """The paper's rule: ``s_p / depth_p > factor * sigma_p``."""
    return slack > factor * sigma * depths


def solve_slack_lp(model: ResidualModel, sigma: np.ndarray, weights, norm: str, min_depth: float,
                   backend: SolverBackend, solver_options: SolverOptions, quadratic: bool = False,
                   initial_x: np.ndarray | None = None) -> SlackSolution:
    """Solve the L1-slack LP once (an SOCP for norm "2", a QP if quadratic).

    ``initial_x``: a warm start ``[theta, s]`` for the LP (``SolverOptions.initial_x``; only ``fast`` uses it).
    """
    if norm in ("inf", "1") and not quadratic:
        if initial_x is not None:
            solver_options = replace(solver_options, initial_x=initial_x)
        lp = build_slack_lp(model, sigma, weights, norm=norm, min_depth=min_depth)
        release_freed_memory()  # the builders' temporaries, before the solver allocates (colmap_linf/memory.py)
        res = solve_or_raise(backend, lp, solver_options, what="L1-slack LP")
    else:
        lp = build_slack_program(model, sigma, weights, norm=norm, min_depth=min_depth, quadratic=quadratic)
        res = solve_program(backend, lp, solver_options, what="slack program")
    theta = res.x[lp.info["theta"]]
    # the IPM's slacks are feasible to tolerance; take the exact minimal ones for theta
    slack = minimal_slack(model, theta, sigma, norm)
    return SlackSolution(theta, slack, model.depths(theta), res)


def minimal_slack(model: ResidualModel, theta: np.ndarray, sigma: np.ndarray, norm: str = "inf") -> np.ndarray:
    """The smallest s_p >= 0 that makes observation p feasible at ``theta``."""
    size = numerator_norms(model, theta, norm)
    return np.maximum(size - sigma * model.depths(theta), 0.0)


def estimate_l1(model: ResidualModel, sigma: np.ndarray, options: L1Options,
                backend: SolverBackend, solver_options: SolverOptions) -> EstimateResult:
    """Solve problem (9), optionally re-weighted by depth, and mark outliers."""
    sigma = np.broadcast_to(np.asarray(sigma, float), (model.num_observations,))
    sol = solve_slack_lp(model, sigma, None, options.norm, options.min_depth, backend, solver_options)
    solves = [sol.result]
    logger.debug("l1 pass 1: objective %.6g, %d iterations, %.2fs", sol.result.objective, sol.result.iterations,
                 sol.result.seconds)
    if options.depth_weighted:
        weights = 1.0 / np.maximum(sol.depths, options.min_depth)
        sol = solve_slack_lp(model, sigma, weights, options.norm, options.min_depth, backend, solver_options)
        solves.append(sol.result)
        logger.debug("l1 pass 2 (depth-weighted): objective %.6g", sol.result.objective)
    outliers = outlier_mask(sol.slack, sol.depths, sigma, options.outlier_factor)
    return EstimateResult(theta=sol.theta, outliers=outliers, depths=sol.depths, slack=sol.slack,
                          objective=float(solves[-1].objective), solves=solves,
                          info={"passes": len(solves)})
