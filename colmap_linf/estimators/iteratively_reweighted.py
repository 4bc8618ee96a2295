"""``irlp`` and ``irqp``: iteratively reweighted L1 (LP) and L2 (QP) maximum consensus.

Purkait, Zach & Eriksson [1]_, problem (S1): repeat the weighted slack
problem ``min sum_p w_p s_p`` with ``w_p = 1 / (s_p + gamma)`` from the
previous slacks; at most L = 25 iterations, stop when the surrogate objective
``sum_p s_p / (s_p + gamma)`` changes by less than zeta = 1e-4. (S2) of the
supplement (``irqp``): ``min sum_p w_p s_p^2``, ``w_p = 1 / (s_p^2 + gamma)``,
a QP per iteration (Clarabel); there gamma is in squared units, as in (S2).

Units. The paper's gamma = 0.01 is in residual units (its hyperplane data,
eps = 0.3). Here the slack ``s_p`` of the program is in numerator units
(residual x depth), so the weight uses ``gamma_p * depth_p`` at the previous
iterate: ``w_p = 1 / (s_p + gamma_p depth_p)``; ``gamma_p = gamma`` pixels
converted to normalized units (``gamma / px_per_norm_p``) when the pixel
scale is known, else gamma in the model's units. For linear residuals
(depth 1) this is exactly (S1). For (S2), as in the
paper, gamma is in squared units: ``w_p = 1 / (s_p^2 + gamma (u_p depth_p)^2)``
with ``u_p`` the normalized units per pixel (1 without a pixel scale).

Initialisation ``init``: "ones" (s0 = 1, the paper's default: the first
iteration is the plain L1 problem), "l1" (the slacks of the L1 solution) or
"linf" (the slacks at the L-inf estimate).

References
----------
.. [1] P. Purkait, C. Zach and A. Eriksson, "Maximum consensus parameter estimation by reweighted L1
   methods", Energy Minimization Methods in Computer Vision and Pattern Recognition (EMMCVPR), 2017.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..log import logger
from ..problem import ResidualModel
from ..solvers import SolverBackend, SolverOptions
from .base import EstimateResult
from .l1_slack import minimal_slack, outlier_mask, solve_slack_lp
from .linf import linf_units, minimize_max_residual
from .options import IR_INITS as INITS
from .options import IRLPOptions, IRQPOptions
from .subproblems import unit_scale

__all__ = ["INITS", "IRLPOptions", "IRQPOptions", "estimate_irlp", "estimate_irqp"]


@dataclass(frozen=True)
class _Start:
    """The first iterate: slacks s0 and, unless s0 = 1, the estimate and its depths."""

    theta: np.ndarray | None
    slack: np.ndarray
    depths: np.ndarray | None


def _start(model, sigma, options: IRLPOptions, backend, solver_options, px_per_norm, solves: list) -> _Start:
    """The initialisation ``options.init``; the programs it solves are appended to ``solves``."""
    if options.init == "ones":
        return _Start(None, np.ones(model.num_observations), None)
    if options.init == "l1":
        sol = solve_slack_lp(model, sigma, None, options.norm, options.min_depth, backend, solver_options)
        solves.append(sol.result)
        return _Start(sol.theta, sol.slack, sol.depths)
    scaled, _ = linf_units(model, px_per_norm)
    sol = minimize_max_residual(scaled, options.norm, "dinkelbach", 1e-3, options.min_depth, backend,
                                solver_options)
    solves += sol.solves
    return _Start(sol.theta, minimal_slack(model, sol.theta, sigma, options.norm), model.depths(sol.theta))


def _reweighted(model, sigma, options: IRLPOptions, backend, solver_options, px_per_norm, quadratic: bool):
    N = model.num_observations
    sigma = np.broadcast_to(np.asarray(sigma, float), (N,))
    if options.init not in INITS:
        raise ValueError(f"init {options.init!r} is not one of {', '.join(INITS)}")
    unit = unit_scale(px_per_norm, N)
    gam = options.gamma * unit
    solves = []
    start = _start(model, sigma, options, backend, solver_options, px_per_norm, solves)
    theta, s, depth = start.theta, start.slack, start.depths

    def surrogate(s, depth):
        if quadratic:  # (S2): gamma in squared residual units
            return float(np.sum(s**2 / (s**2 + options.gamma * (unit * depth) ** 2)))
        return float(np.sum(s / (s + gam * depth)))

    previous = None if depth is None else surrogate(s, depth)
    iterations = 0
    for _ in range(int(options.max_iterations)):
        if depth is None:
            w = np.ones(N)  # s0 = 1: uniform weights
        elif quadratic:
            w = 1.0 / (s**2 + options.gamma * (unit * depth) ** 2)
        else:
            w = 1.0 / (s + gam * depth)
        w = w / w.max()  # scale-free: keeps the program well conditioned
        x0 = np.concatenate([theta, s]) if options.warm_start and theta is not None else None
        sol = solve_slack_lp(model, sigma, w, options.norm, options.min_depth, backend, solver_options,
                             quadratic=quadratic, initial_x=x0)
        theta, s, depth = sol.theta, sol.slack, sol.depths
        solves.append(sol.result)
        iterations += 1
        value = surrogate(s, depth)
        logger.debug("%s iteration %d: surrogate %.6g, %d positive slacks", "irqp" if quadratic else "irlp",
                     iterations, value, int(np.sum(s > 0)))
        if previous is not None and abs(previous - value) < options.tolerance:
            break
        previous = value
    outliers = outlier_mask(s, depth, sigma, options.outlier_factor)
    return EstimateResult(theta=theta, outliers=outliers, depths=depth, slack=s, objective=surrogate(s, depth),
                          solves=solves, info={"iterations": iterations, "init": options.init,
                                               "surrogate": surrogate(s, depth)})


def estimate_irlp(model: ResidualModel, sigma: np.ndarray, options: IRLPOptions, backend: SolverBackend,
                  solver_options: SolverOptions, px_per_norm=None) -> EstimateResult:
    """IR-LP, problem (S1): reweighted L1-slack LPs (SOCPs for norm 2)."""
    return _reweighted(model, sigma, options, backend, solver_options, px_per_norm, quadratic=False)


def estimate_irqp(model: ResidualModel, sigma: np.ndarray, options: IRQPOptions, backend: SolverBackend,
                  solver_options: SolverOptions, px_per_norm=None) -> EstimateResult:
    """IR-QP, problem (S2): reweighted squared-slack QPs (Clarabel)."""
    return _reweighted(model, sigma, options, backend, solver_options, px_per_norm, quadratic=True)
