"""``dk``: the two-step procedure of Dalalyan & Keriven (000_..., section 4.3).

Step 1: the L1-slack LP (9) over all observations (``l1``), optionally
followed by the depth-weighted pass (weights 1/(c_p.theta_hat)); its
outliers are the observations with ``s_p / depth_p > factor * sigma_p``.
Step 2: the L-inf bisection (or Dinkelbach) on the inliers ``J`` only,
started from ``theta_hat``, i.e. ``gamma_upper = C_inf(theta_hat)`` on J.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..log import logger
from ..problem import ResidualModel
from ..solvers import SolverBackend, SolverOptions
from .base import EstimateResult, register
from .common import linf_on_subset
from .l1 import L1Options, estimate_l1
from .linf import program_counts


@dataclass
class DKOptions:
    """Options of the ``dk`` estimator."""

    outlier_factor: float = 0.25  # step 1 outlier when slack/depth > factor * sigma (paper: 1/4)
    depth_weighted: bool = False  # the optional depth-weighted L1 pass between the two steps
    norm: str = "inf"  # residual norm of one observation: "inf", "1" or "2"
    min_depth: float = 1.0  # cheirality / scale gauge: every depth >= this
    method: str = "bisection"  # L-inf method of step 2: "bisection" or "dinkelbach"
    gap: float = 1e-3  # L-inf stopping gap (pixels when px_per_norm is known)
    max_iterations: int = 100  # convex programs of step 2, at most


@register("dk", DKOptions)
def estimate_dk(model: ResidualModel, sigma: np.ndarray, options: DKOptions, backend: SolverBackend,
                solver_options: SolverOptions, px_per_norm=None) -> EstimateResult:
    """L1 pass(es), then L-inf on the inliers from the L1 estimate."""
    sigma = np.broadcast_to(np.asarray(sigma, float), (model.num_observations,))
    step1 = estimate_l1(model, sigma, L1Options(options.outlier_factor, options.depth_weighted, options.norm,
                                                options.min_depth), backend, solver_options)
    inliers = ~step1.outliers
    if not inliers.any():
        return step1
    theta, sol, r, _ = linf_on_subset(model, inliers, step1.theta, px_per_norm, options.norm, options.method,
                                      options.gap, options.min_depth, backend, solver_options,
                                      options.max_iterations)
    logger.info("dk: %d outliers from the L1 step; L-inf on %d inliers in [%.6g, %.6g]",
                int(step1.outliers.sum()), int(inliers.sum()), sol.gamma_lower, sol.gamma_upper)
    info = {"l1_passes": step1.info["passes"], "l1_objective": step1.objective, "gamma_lower": sol.gamma_lower,
            "gamma_upper": sol.gamma_upper, "units": "px" if px_per_norm is not None else "model",
            "linf_programs": len(sol.solves), **program_counts(sol)}
    return EstimateResult(theta=theta, outliers=step1.outliers, depths=model.depths(theta), slack=step1.slack,
                          objective=sol.gamma_upper, solves=step1.solves + sol.solves, info=info)
