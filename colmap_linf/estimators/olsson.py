"""``olsson``: Olsson-Eriksson-Hartley outlier removal using duality (001_..., section 2, eq. (1)).

Solve the L1-slack problem on the remaining measurements, remove every
measurement with positive slack (residual above sigma), repeat until the
solution has no positive slack. Each round removes at least one outlier
(Olsson et al., CVPR 2010).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..log import logger
from ..problem import ResidualModel
from ..problem.feasibility import residual_norms
from ..solvers import SolverBackend, SolverOptions
from .base import EstimateResult, register
from .common import positive_residual, slack_on_subset


@dataclass
class OlssonOptions:
    """Options of the ``olsson`` estimator."""

    norm: str = "inf"  # residual norm of one observation: "inf", "1" or "2"
    min_depth: float = 1.0  # cheirality / scale gauge: every depth >= this
    slack_tol: float = 1e-5  # slack counts as positive when residual > sigma (1 + slack_tol)
    max_cycles: int = 1000  # safety bound on the number of LPs


@register("olsson", OlssonOptions)
def estimate_olsson(model: ResidualModel, sigma: np.ndarray, options: OlssonOptions, backend: SolverBackend,
                    solver_options: SolverOptions, px_per_norm=None) -> EstimateResult:
    """Repeat the L1-slack LP, removing the positive-slack measurements, until none is left."""
    N = model.num_observations
    sigma = np.broadcast_to(np.asarray(sigma, float), (N,))
    active = np.ones(N, bool)
    theta = np.zeros(model.num_variables)
    solves, cycles = [], 0
    while active.any() and cycles < options.max_cycles:
        theta, _, _, res, idx = slack_on_subset(model, active, theta, sigma, None, options.norm, options.min_depth,
                                                backend, solver_options)
        solves.append(res)
        cycles += 1
        pos = positive_residual(residual_norms(model, theta, options.norm)[idx], sigma[idx], options.slack_tol)
        if not pos.any():
            break
        active[idx[pos]] = False
    logger.info("olsson: %d LPs, %d measurements removed", cycles, int((~active).sum()))
    return EstimateResult(theta=theta, outliers=~active, depths=model.depths(theta), slack=None,
                          objective=float(solves[-1].objective), solves=solves,
                          info={"cycles": cycles, "removed": int((~active).sum())})
