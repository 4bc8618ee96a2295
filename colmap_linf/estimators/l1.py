"""``l1``: the outlier-aware L1/L-inf estimator of Dalalyan & Keriven.

Problem (9) with one slack per observation shared by its two coordinates::

    min  sum_p w_p s_p
    s.t. |a_pl.theta + b_pl| <= sigma_p (c_p.theta + d_p) + s_p,   l = 1, 2
         c_p.theta + d_p >= 1,   s_p >= 0

Observation p is an outlier when ``s_p / (c_p.theta + d_p) > factor * sigma_p``
(the paper's rule, section 7.1, factor 1/4). Optionally a second pass with the
weights ``w_p = 1 / (c_p.theta_hat + d_p)`` (section 4.3).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from ..log import logger
from ..memory import release_freed_memory
from ..problem import ResidualModel, build_slack_lp
from ..problem.feasibility import build_slack_program, numerator_norms
from ..solvers import SolverBackend, SolverOptions, solve_or_raise, solve_program
from .base import EstimateResult, register


@dataclass
class L1Options:
    """Options of the ``l1`` estimator."""

    outlier_factor: float = 0.25  # outlier when slack/depth > factor * sigma (paper: 1/4)
    depth_weighted: bool = False  # second pass with weights 1/depth (section 4.3)
    norm: str = "inf"  # residual norm of one observation: "inf", "1" (LP) or "2" (SOCP, Clarabel)
    min_depth: float = 1.0  # cheirality / scale gauge: every depth >= this


def outlier_mask(slack: np.ndarray, depths: np.ndarray, sigma: np.ndarray, factor: float) -> np.ndarray:
    """The paper's rule: ``s_p / depth_p > factor * sigma_p``."""
    return slack > factor * sigma * depths


def solve_slack_lp(model: ResidualModel, sigma: np.ndarray, weights, norm: str, min_depth: float,
                   backend: SolverBackend, solver_options: SolverOptions, quadratic: bool = False,
                   initial_x: np.ndarray | None = None):
    """Solve the L1-slack LP once (an SOCP for norm "2", a QP if quadratic); return (theta, slack, depths, result).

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
    return theta, slack, model.depths(theta), res


def minimal_slack(model: ResidualModel, theta: np.ndarray, sigma: np.ndarray, norm: str = "inf") -> np.ndarray:
    """The smallest s_p >= 0 that makes observation p feasible at ``theta``."""
    size = numerator_norms(model, theta, norm)
    return np.maximum(size - sigma * model.depths(theta), 0.0)


@register("l1", L1Options)
def estimate_l1(model: ResidualModel, sigma: np.ndarray, options: L1Options,
                backend: SolverBackend, solver_options: SolverOptions, px_per_norm=None) -> EstimateResult:
    """Solve problem (9), optionally re-weighted by depth, and mark outliers."""
    sigma = np.broadcast_to(np.asarray(sigma, float), (model.num_observations,))
    theta, slack, depths, res = solve_slack_lp(model, sigma, None, options.norm, options.min_depth,
                                               backend, solver_options)
    solves = [res]
    logger.debug("l1 pass 1: objective %.6g, %d iterations, %.2fs", res.objective, res.iterations, res.seconds)
    if options.depth_weighted:
        weights = 1.0 / np.maximum(depths, options.min_depth)
        theta, slack, depths, res = solve_slack_lp(model, sigma, weights, options.norm, options.min_depth,
                                                   backend, solver_options)
        solves.append(res)
        logger.debug("l1 pass 2 (depth-weighted): objective %.6g", res.objective)
    outliers = outlier_mask(slack, depths, sigma, options.outlier_factor)
    return EstimateResult(theta=theta, outliers=outliers, depths=depths, slack=slack,
                          objective=float(solves[-1].objective), solves=solves,
                          info={"passes": len(solves)})
