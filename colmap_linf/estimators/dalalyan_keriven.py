"""``dk``: the two-step procedure of Dalalyan & Keriven [1]_, section 4.3.

Step 1: the L1-slack LP (9) over all observations (``l1``), optionally
followed by the depth-weighted pass (weights 1/(c_p.theta_hat)); its
outliers are the observations with ``s_p / depth_p > factor * sigma_p``.
Step 2: the L-inf bisection (or Dinkelbach) on the inliers ``J`` only,
started from ``theta_hat``, i.e. ``gamma_upper = C_inf(theta_hat)`` on J.

References
----------
.. [1] A. Dalalyan and R. Keriven, "Robust estimation for an inverse problem arising in multiview
   geometry", Journal of Mathematical Imaging and Vision 43(1), 10-23, 2012.
"""

from __future__ import annotations

import numpy as np

from ..log import logger
from ..problem import ResidualModel
from ..solvers import SolverBackend, SolverOptions
from .base import EstimateResult
from .l1_slack import L1Options, estimate_l1
from .linf import program_counts
from .options import DKOptions
from .subproblems import linf_on_subset

__all__ = ["DKOptions", "estimate_dk"]


def estimate_dk(model: ResidualModel, sigma: np.ndarray, options: DKOptions, backend: SolverBackend,
                solver_options: SolverOptions, px_per_norm=None) -> EstimateResult:
    """L1 pass(es), then L-inf on the inliers from the L1 estimate."""
    sigma = np.broadcast_to(np.asarray(sigma, float), (model.num_observations,))
    step1 = estimate_l1(model, sigma, L1Options(options.outlier_factor, options.depth_weighted, options.norm,
                                                options.min_depth), backend, solver_options)
    inliers = ~step1.outliers
    if not inliers.any():
        return step1
    step2 = linf_on_subset(model, inliers, step1.theta, px_per_norm, options.norm, options.method, options.gap,
                           options.min_depth, backend, solver_options, options.max_iterations)
    sol, theta = step2.solution, step2.theta
    logger.info("dk: %d outliers from the L1 step; L-inf on %d inliers in [%.6g, %.6g]",
                int(step1.outliers.sum()), int(inliers.sum()), sol.gamma_lower, sol.gamma_upper)
    info = {"l1_passes": step1.info["passes"], "l1_objective": step1.objective, "gamma_lower": sol.gamma_lower,
            "gamma_upper": sol.gamma_upper, "units": "px" if px_per_norm is not None else "model",
            "linf_programs": len(sol.solves), **program_counts(sol)}
    return EstimateResult(theta=theta, outliers=step1.outliers, depths=model.depths(theta), slack=step1.slack,
                          objective=sol.gamma_upper, solves=step1.solves + sol.solves, info=info)
