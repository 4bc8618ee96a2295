"""``sh``: Sim-Hartley outlier removal by repeated L-inf (000_..., section 6; 001_..., section 6).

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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError
from ..log import logger
from ..problem import ResidualModel
from ..problem.feasibility import residual_norms
from ..solvers import SolverBackend, SolverOptions
from .base import EstimateResult, register
from .common import linf_on_subset, slack_on_subset


@dataclass
class SHOptions:
    """Options of the ``sh`` estimator."""

    max_removed: int | None = None  # stop once more than this many measurements are removed (None: no limit)
    support_tol: float = 0.01  # support set taken at the level max - support_tol (pixels when px_per_norm is known)
    support: str = "slack"  # "slack": positive slacks of the L1 LP at that level; "residual": residual >= level
    norm: str = "inf"  # residual norm of one observation: "inf", "1" or "2"
    method: str = "dinkelbach"  # L-inf method of every cycle: "bisection" or "dinkelbach"
    gap: float = 1e-3  # L-inf stopping gap per cycle (pixels when px_per_norm is known)
    min_depth: float = 1.0  # cheirality / scale gauge: every depth >= this
    max_cycles: int = 10000  # safety bound on the number of L-inf solves


@register("sh", SHOptions)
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
        theta, sol, r, idx = linf_on_subset(model, active, theta, px_per_norm, options.norm, options.method,
                                            options.gap, options.min_depth, backend, solver_options, warm=warm)
        warm = True
        solves += sol.solves
        cycles += 1
        r_model = residual_norms(model, theta, options.norm)[idx]
        if np.all(r_model <= sigma[idx]):
            break
        level = sol.gamma_upper - options.support_tol
        support = idx[r >= level]
        if options.support == "slack" and level > 0:
            level_obs = np.zeros(N)  # the level per observation in the model's (normalized) units
            level_obs[idx] = level / (np.asarray(px_per_norm)[idx] if px_per_norm is not None else 1.0)
            _, slack, depths, res, idx2 = slack_on_subset(model, active, theta, level_obs, None, options.norm,
                                                          options.min_depth, backend, solver_options)
            solves.append(res)
            violated = idx2[slack > 1e-3 * level_obs[idx2] * depths]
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
