"""``olsson``: Olsson-Eriksson-Hartley outlier removal using duality [1]_ (as in [2]_, section 2, eq. (1)).

Solve the L1-slack problem on the remaining measurements, remove every
measurement with positive slack (residual above sigma), repeat until the
solution has no positive slack. Each round removes at least one outlier
(Olsson et al., CVPR 2010).

References
----------
.. [1] C. Olsson, A. Eriksson and R. Hartley, "Outlier removal using duality", IEEE Conference on Computer
   Vision and Pattern Recognition (CVPR), 2010.
.. [2] P. Purkait, C. Zach and A. Eriksson, "Maximum consensus parameter estimation by reweighted L1
   methods", Energy Minimization Methods in Computer Vision and Pattern Recognition (EMMCVPR), 2017.
"""

from __future__ import annotations

import numpy as np

from ..log import logger
from ..problem import ResidualModel
from ..problem.feasibility import residual_norms
from ..solvers import SolverBackend, SolverOptions
from .base import EstimateResult
from .options import OlssonOptions
from .subproblems import positive_residual, slack_on_subset

__all__ = ["OlssonOptions", "estimate_olsson"]


def estimate_olsson(model: ResidualModel, sigma: np.ndarray, options: OlssonOptions, backend: SolverBackend,
                    solver_options: SolverOptions) -> EstimateResult:
    """Repeat the L1-slack LP, removing the positive-slack measurements, until none is left."""
    N = model.num_observations
    sigma = np.broadcast_to(np.asarray(sigma, float), (N,))
    active = np.ones(N, bool)
    theta = np.zeros(model.num_variables)
    solves, cycles = [], 0
    while active.any() and cycles < options.max_cycles:
        sub = slack_on_subset(model, active, theta, sigma, None, options.norm, options.min_depth, backend,
                              solver_options)
        theta, idx = sub.theta, sub.indices
        solves.append(sub.result)
        cycles += 1
        pos = positive_residual(residual_norms(model, theta, options.norm)[idx], sigma[idx], options.slack_tol)
        if not pos.any():
            break
        active[idx[pos]] = False
    logger.info("olsson: %d LPs, %d measurements removed", cycles, int((~active).sum()))
    return EstimateResult(theta=theta, outliers=~active, depths=model.depths(theta), slack=None,
                          objective=float(solves[-1].objective), solves=solves,
                          info={"cycles": cycles, "removed": int((~active).sum())})
