"""``kk``: Kanade-Ke with a presumed number of outliers (000_..., section 6).

Find the smallest threshold gamma whose L1-slack solution (the ``l1`` LP with
``sigma = gamma``) has at most ``num_outliers`` observations with positive
slack, by bisection on gamma; those observations are the outliers and the L1
solution at that gamma is the estimate. gamma is in pixels when the pixel
scale is known (``sigma_p = gamma / px_per_norm_p``), else in model units.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..log import logger
from ..problem import ResidualModel
from ..problem.feasibility import residual_norms
from ..solvers import SolverBackend, SolverOptions
from .base import EstimateResult, register
from .common import positive_residual, unit_scale
from .l1 import solve_slack_lp


@dataclass
class KKOptions:
    """Options of the ``kk`` estimator."""

    num_outliers: int = 0  # m: the presumed number of outliers
    gap: float = 1e-3  # bisection stops when the gamma bracket is narrower (pixels when px_per_norm is known)
    norm: str = "inf"  # residual norm of one observation: "inf", "1" or "2"
    min_depth: float = 1.0  # cheirality / scale gauge: every depth >= this
    slack_tol: float = 1e-5  # slack counts as positive when residual > sigma (1 + slack_tol)
    max_iterations: int = 60  # LPs of the bisection, at most
    warm_start: bool = True  # start each LP of the bisection from the previous solution (fast solver only)


@register("kk", KKOptions)
def estimate_kk(model: ResidualModel, sigma: np.ndarray, options: KKOptions, backend: SolverBackend,
                solver_options: SolverOptions, px_per_norm=None) -> EstimateResult:
    """Bisection on the threshold for at most m positive slacks."""
    N = model.num_observations
    sigma = np.broadcast_to(np.asarray(sigma, float), (N,))
    unit = unit_scale(px_per_norm, N)
    m = int(options.num_outliers)

    previous = []  # the last LP's [theta, s]: the next one's warm start

    def l1_at(gamma):
        s = gamma * unit
        x0 = previous[-1] if options.warm_start and previous else None
        theta, slack, _, res = solve_slack_lp(model, s, None, options.norm, options.min_depth, backend,
                                              solver_options, initial_x=x0)
        previous[:] = [np.concatenate([theta, slack])]
        pos = positive_residual(residual_norms(model, theta, options.norm), s, options.slack_tol)
        return theta, pos, res

    # upper end: the max residual (reporting units) of the L1 solution at the given sigma: no positive slack there
    theta, _, res = l1_at(float(np.median(sigma / unit)))
    solves = [res]
    hi = float(np.max(residual_norms(model, theta, options.norm) / unit)) * (1 + 1e-6)
    best = (theta, np.zeros(N, bool))
    lo, it = 0.0, 0
    while hi - lo > options.gap and it < options.max_iterations:
        it += 1
        mid = 0.5 * (lo + hi)
        th, pos, res = l1_at(mid)
        solves.append(res)
        if pos.sum() <= m:
            hi, best = mid, (th, pos)
        else:
            lo = mid
    theta, outliers = best
    logger.info("kk: gamma = %.6g after %d LPs, %d outliers (m = %d)", hi, it, int(outliers.sum()), m)
    return EstimateResult(theta=theta, outliers=outliers, depths=model.depths(theta), slack=None, objective=hi,
                          solves=solves, info={"gamma": hi, "gamma_lower": lo, "iterations": it,
                                               "units": "px" if px_per_norm is not None else "model"})
