"""``irlp`` and ``irqp``: iteratively reweighted L1 (LP) and L2 (QP) maximum consensus.

Purkait, Zach & Eriksson (001_...), problem (S1): repeat the weighted slack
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
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..log import logger
from ..problem import ResidualModel
from ..solvers import SolverBackend, SolverOptions
from .base import EstimateResult, register
from .common import unit_scale
from .l1 import minimal_slack, outlier_mask, solve_slack_lp
from .linf import linf_units, minimize_max_residual

INITS = ("ones", "l1", "linf")


@dataclass
class IRLPOptions:
    """Options of the ``irlp`` estimator (and of ``irqp``)."""

    gamma: float = 0.01  # the paper's gamma, in pixels when px_per_norm is known, else model units
    max_iterations: int = 25  # L: reweighted programs at most
    tolerance: float = 1e-4  # zeta: stop when the surrogate objective changes by less
    init: str = "ones"  # "ones" (s0 = 1), "l1" or "linf"
    norm: str = "inf"  # residual norm of one observation: "inf", "1" or "2"
    min_depth: float = 1.0  # cheirality / scale gauge: every depth >= this
    outlier_factor: float = 0.25  # outlier when slack/depth > factor * sigma (as l1)
    warm_start: bool = True  # start each reweighted LP from the previous solution (only the fast solver uses it)


@dataclass
class IRQPOptions(IRLPOptions):
    """Options of the ``irqp`` estimator (same fields as ``irlp``)."""


def _reweighted(model, sigma, options: IRLPOptions, backend, solver_options, px_per_norm, quadratic: bool):
    N = model.num_observations
    sigma = np.broadcast_to(np.asarray(sigma, float), (N,))
    if options.init not in INITS:
        raise ValueError(f"init {options.init!r} is not one of {', '.join(INITS)}")
    unit = unit_scale(px_per_norm, N)
    gam = options.gamma * unit
    solves = []
    # initial slacks s0 and reference depths
    theta = None
    if options.init == "ones":
        s, depth = np.ones(N), None
    elif options.init == "l1":
        theta, s, depth, res = solve_slack_lp(model, sigma, None, options.norm, options.min_depth, backend,
                                              solver_options)
        solves.append(res)
    else:
        scaled, _ = linf_units(model, px_per_norm)
        sol = minimize_max_residual(scaled, options.norm, "dinkelbach", 1e-3, options.min_depth, backend,
                                    solver_options)
        solves += sol.solves
        theta = sol.theta
        s, depth = minimal_slack(model, theta, sigma, options.norm), model.depths(theta)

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
        theta, s, depth, res = solve_slack_lp(model, sigma, w, options.norm, options.min_depth, backend,
                                              solver_options, quadratic=quadratic, initial_x=x0)
        solves.append(res)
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


@register("irlp", IRLPOptions)
def estimate_irlp(model: ResidualModel, sigma: np.ndarray, options: IRLPOptions, backend: SolverBackend,
                  solver_options: SolverOptions, px_per_norm=None) -> EstimateResult:
    """IR-LP, problem (S1): reweighted L1-slack LPs (SOCPs for norm 2)."""
    return _reweighted(model, sigma, options, backend, solver_options, px_per_norm, quadratic=False)


@register("irqp", IRQPOptions)
def estimate_irqp(model: ResidualModel, sigma: np.ndarray, options: IRQPOptions, backend: SolverBackend,
                  solver_options: SolverOptions, px_per_norm=None) -> EstimateResult:
    """IR-QP, problem (S2): reweighted squared-slack QPs (Clarabel)."""
    return _reweighted(model, sigma, options, backend, solver_options, px_per_norm, quadratic=True)
