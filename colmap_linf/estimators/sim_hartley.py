"""``sh``: Sim-Hartley outlier removal by repeated L-inf [1]_ (as in [2]_, section 6, and [3]_, section 6).

Repeat: solve the L-inf problem on the remaining measurements, remove its
support set, until the maximal residual is at most sigma (every remaining
residual_p <= sigma_p) or more than ``max_removed`` measurements are gone.
Each cycle warm-starts the L-inf solve from the previous estimate.

The support set. ``support="slack"`` (default): the measurements that the
L1-slack LP at the level ``max - support_tol`` has to violate (positive slack),
i.e. a sparse set that cannot all be brought below the maximum; interior-point
L-inf solutions leave many other residuals within a hair of the maximum, so
``support="residual"`` (residual >= max - support_tol, the paper's literal
rule) removes far too much per cycle on real data.

References
----------
.. [1] K. Sim and R. Hartley, "Removing outliers using the L-infinity norm", IEEE Conference on Computer
   Vision and Pattern Recognition (CVPR), pp. I: 485-494, 2006.
.. [2] A. Dalalyan and R. Keriven, "Robust estimation for an inverse problem arising in multiview
   geometry", Journal of Mathematical Imaging and Vision 43(1), 10-23, 2012.
.. [3] P. Purkait, C. Zach and A. Eriksson, "Maximum consensus parameter estimation by reweighted L1
   methods", Energy Minimization Methods in Computer Vision and Pattern Recognition (EMMCVPR), 2017.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..log import logger
from ..problem import ResidualModel
from ..problem.feasibility import residual_norms
from ..solvers import SolverBackend, SolverOptions
from .base import EstimateResult
from .options import SHOptions
from .subproblems import linf_on_subset, slack_on_subset

__all__ = ["SHOptions", "estimate_sh"]


def estimate_sh(model: ResidualModel, sigma: np.ndarray, options: SHOptions, backend: SolverBackend,
                solver_options: SolverOptions, px_per_norm=None) -> EstimateResult:
    """Remove the L-inf support set until max residual <= sigma."""
    if options.support not in ("slack", "residual"):
        raise InputError(f"sh: support must be 'slack' or 'residual', not {options.support!r}")
    N = model.num_observations
    sigma = np.broadcast_to(np.asarray(sigma, float), (N,))
    limit = N if options.max_removed is None else int(options.max_removed)
    active = np.ones(N, bool)
    theta = np.zeros(model.num_variables)
    solves, cycles, warm, sol = [], 0, False, None
    while active.sum() > 0 and cycles < options.max_cycles:
        step = linf_on_subset(model, active, theta, px_per_norm, options.norm, options.method, options.gap,
                              options.min_depth, backend, solver_options, warm=warm)
        theta, sol, idx = step.theta, step.solution, step.indices
        warm = True
        solves += sol.solves
        cycles += 1
        r_model = residual_norms(model, theta, options.norm)[idx]
        if np.all(r_model <= sigma[idx]):
            break
        level = sol.gamma_upper - options.support_tol
        support = idx[step.residuals >= level]
        if options.support == "slack" and level > 0:
            violated = _slack_violators(model, active, theta, level, idx, px_per_norm, options, backend,
                                        solver_options, solves)
            if len(violated):
                support = violated
        active[support] = False
        logger.debug("sh cycle %d: max %.6g, removed %d (total %d)", cycles, sol.gamma_upper, len(support),
                     int((~active).sum()))
        if (~active).sum() > limit:
            break
    outliers = ~active
    logger.info("sh: %d cycles, %d measurements removed", cycles, int(outliers.sum()))
    return EstimateResult(theta=theta, outliers=outliers, depths=model.depths(theta), slack=None,
                          objective=float(sol.gamma_upper) if sol else float("nan"), solves=solves,
                          info={"cycles": cycles, "removed": int(outliers.sum()),
                                "gamma_upper": float(sol.gamma_upper) if sol else float("nan"),
                                "units": "px" if px_per_norm is not None else "model"})


def _slack_violators(model: ResidualModel, active: np.ndarray, theta: np.ndarray, level: float, idx: np.ndarray,
                     px_per_norm, options: SHOptions, backend, solver_options, solves: list) -> np.ndarray:
    """The observations the L1-slack LP at ``level`` (reporting units) must violate; its solve is appended."""
    N = model.num_observations
    level_obs = np.zeros(N)  # the level per observation in the model's (normalized) units
    level_obs[idx] = level / (np.asarray(px_per_norm)[idx] if px_per_norm is not None else 1.0)
    sub = slack_on_subset(model, active, theta, level_obs, None, options.norm, options.min_depth, backend,
                          solver_options)
    solves.append(sub.result)
    return sub.indices[sub.slack > 1e-3 * level_obs[sub.indices] * sub.depths]
