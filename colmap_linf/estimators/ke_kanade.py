"""``kk``: Ke-Kanade [1]_ with a presumed number of outliers, as described by Dalalyan & Keriven [2]_, section 6.

Find the smallest threshold gamma whose L1-slack solution (the ``l1`` LP with
``sigma = gamma``) has at most ``num_outliers`` observations with positive
slack, by bisection on gamma; those observations are the outliers and the L1
solution at that gamma is the estimate. gamma is in pixels when the pixel
scale is known (``sigma_p = gamma / px_per_norm_p``), else in model units.

References
----------
.. [1] Q. Ke and T. Kanade, "Quasiconvex optimization for robust geometric reconstruction",
   International Conference on Computer Vision (ICCV), pp. II: 986-993, 2005.
.. [2] A. Dalalyan and R. Keriven, "Robust estimation for an inverse problem arising in multiview
   geometry", Journal of Mathematical Imaging and Vision 43(1), 10-23, 2012.
"""

from __future__ import annotations

import numpy as np

from ..log import logger
from ..problem import ResidualModel
from ..problem.feasibility import residual_norms
from ..solvers import SolverBackend, SolverOptions
from .base import EstimateResult
from .l1_slack import SlackSolution, solve_slack_lp
from .options import KKOptions
from .subproblems import positive_residual, unit_scale

__all__ = ["KKOptions", "estimate_kk"]


def estimate_kk(model: ResidualModel, sigma: np.ndarray, options: KKOptions, backend: SolverBackend,
                solver_options: SolverOptions, px_per_norm=None) -> EstimateResult:
    """Bisection on the threshold for at most m positive slacks."""
    N = model.num_observations
    sigma = np.broadcast_to(np.asarray(sigma, float), (N,))
    unit = unit_scale(px_per_norm, N)
    m = int(options.num_outliers)

    previous = []  # the last LP's [theta, s]: the next one's warm start

    def l1_at(gamma) -> SlackSolution:
        x0 = previous[-1] if options.warm_start and previous else None
        sol = solve_slack_lp(model, gamma * unit, None, options.norm, options.min_depth, backend, solver_options,
                             initial_x=x0)
        previous[:] = [np.concatenate([sol.theta, sol.slack])]
        return sol

    def positives(sol: SlackSolution, gamma) -> np.ndarray:
        return positive_residual(residual_norms(model, sol.theta, options.norm), gamma * unit, options.slack_tol)

    # upper end: the max residual (reporting units) of the L1 solution at the given sigma: no positive slack there
    sol = l1_at(float(np.median(sigma / unit)))
    solves = [sol.result]
    hi = float(np.max(residual_norms(model, sol.theta, options.norm) / unit)) * (1 + 1e-6)
    theta, outliers = sol.theta, np.zeros(N, bool)
    lo, it = 0.0, 0
    while hi - lo > options.gap and it < options.max_iterations:
        it += 1
        mid = 0.5 * (lo + hi)
        sol = l1_at(mid)
        solves.append(sol.result)
        pos = positives(sol, mid)
        if pos.sum() <= m:
            hi, theta, outliers = mid, sol.theta, pos
        else:
            lo = mid
    logger.info("kk: gamma = %.6g after %d LPs, %d outliers (m = %d)", hi, it, int(outliers.sum()), m)
    return EstimateResult(theta=theta, outliers=outliers, depths=model.depths(theta), slack=None, objective=hi,
                          solves=solves, info={"gamma": hi, "gamma_lower": lo, "iterations": it,
                                               "units": "px" if px_per_norm is not None else "model"})
