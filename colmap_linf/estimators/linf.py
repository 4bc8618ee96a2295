"""``linf``: minimise the largest reprojection error, with a certified bracket.

Dalalyan & Keriven (000_..., section 3): ``min_theta max_p ||r_p(theta)||_s``
subject to the cheirality / scale gauge ``c_p.theta + d_p >= min_depth``. The
sublevel sets are convex, so the minimum is found by a sequence of convex
feasibility problems ``P_{s,gamma}`` (LPs for s = inf, 1; SOCPs for s = 2),
each written here as ``min t s.t. ||A_p theta + b_p|| - gamma depth_p <= t``
(feasible iff t <= 0).

Two methods:

* ``bisection`` (the paper's algorithm): halve ``[gamma_lower, gamma_upper]``.
* ``dinkelbach``: the Dinkelbach-type iteration for generalized fractional
  programs (Crouzeix-Ferland-Schaible; Gugat's method, the baseline of
  002_...): ``theta_{k+1} = argmin max_p (f_p - gamma_k g_p) / g_p(theta_k)``,
  ``gamma_{k+1} = C_inf(theta_{k+1})``; it decreases ``gamma_upper``
  superlinearly; when it stalls one feasibility problem at
  ``gamma_upper - gap/2`` certifies the lower bound (or improves the point).

The certificate. If the level program at ``gamma`` has ``t* > 0`` no
placement with every depth >= min_depth reaches max error ``gamma``; if
``t* <= 0`` then still ``gamma* >= gamma + t*/min_depth`` (take the optimum
theta*: every f_p(theta*) - gamma g_p(theta*) <= (gamma* - gamma) g_p(theta*),
and min_p g_p(theta*) >= min_depth). ``gamma_lower`` is the best such bound,
discounted by the solver tolerance. Units: pixels when the caller passes the
per-observation pixel scale ``px_per_norm`` (``clean`` does), else the model's
own units.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..log import logger
from ..problem import ResidualModel
from ..problem.feasibility import build_level_program, check_norm, residual_norms, scale_residuals
from ..solvers import SolverBackend, SolverOptions, solve_program
from .base import EstimateResult, register

METHODS = ("bisection", "dinkelbach")


@dataclass
class LinfOptions:
    """Options of the ``linf`` estimator."""

    method: str = "bisection"  # "bisection" (000_ section 3) or "dinkelbach" (Dinkelbach/Gugat-type)
    norm: str = "inf"  # residual norm of one observation: "inf", "1" (LPs) or "2" (SOCPs)
    gap: float = 1e-3  # stop when gamma_upper - gamma_lower < gap (pixels when px_per_norm is known)
    max_iterations: int = 100  # convex programs per L-inf solve, at most
    min_depth: float = 1.0  # cheirality / scale gauge: every depth >= this
    flag_above_sigma: bool = False  # mark observations with residual > sigma as outliers (default: none)


@dataclass
class LinfSolution:
    """Result of one L-inf solve (units of the model it was given)."""

    theta: np.ndarray
    gamma_lower: float  # certificate: no theta with depths >= min_depth has max error below this
    gamma_upper: float  # max error of theta
    iterations: int
    solves: list = field(default_factory=list)


def _tolerance(solver_options: SolverOptions, gamma: float, min_depth: float) -> float:
    """Safety margin on t* for the solver's own accuracy."""
    return 10.0 * max(solver_options.tolerance, 1e-9) * (1.0 + abs(gamma) * min_depth)


def _level(model, gamma, norm, min_depth, backend, solver_options, **kw):
    prog = build_level_program(model, gamma, norm, min_depth, **kw)
    res = solve_program(backend, prog, solver_options, what="L-inf feasibility program")
    x = res.x
    return x[prog.info["theta"]], float(x[prog.info["t"]]), res


def _lower_from_level(gamma: float, t: float, tol: float, min_depth: float) -> float:
    if t - tol > 0:
        return gamma  # infeasible at gamma
    return max(0.0, gamma + (t - tol) / min_depth)


def minimize_max_residual(model: ResidualModel, norm: str = "inf", method: str = "bisection", gap: float = 1e-3,
                          min_depth: float = 1.0, backend: SolverBackend | None = None,
                          solver_options: SolverOptions | None = None, theta0: np.ndarray | None = None,
                          max_iterations: int = 100) -> LinfSolution:
    """Minimise ``max_p ||r_p(theta)||_norm`` over depths >= min_depth; see the module docstring."""
    from ..solvers import ClarabelBackend

    norm = check_norm(norm)
    if method not in METHODS:
        raise ValueError(f"L-inf method {method!r} is not one of {', '.join(METHODS)}")
    backend = backend or ClarabelBackend()
    solver_options = solver_options or SolverOptions()
    solves = []
    # Step 1-2: a cheirality-feasible start (min max numerator), gamma_l = 0, gamma_u = C(theta)
    if theta0 is None:
        theta0, _, res = _level(model, 0.0, norm, min_depth, backend, solver_options)
        solves.append(res)
    theta = theta0
    gu = float(residual_norms(model, theta, norm).max())
    gl = 0.0
    homogeneous = not np.any(model.b) and not np.any(model.d)

    def feasibility(gamma):
        nonlocal theta, gu, gl
        th, t, res = _level(model, gamma, norm, min_depth, backend, solver_options, t_lower=-gamma * min_depth)
        solves.append(res)
        gl = max(gl, _lower_from_level(gamma, t, _tolerance(solver_options, gamma, min_depth), min_depth))
        g_new = float(residual_norms(model, th, norm).max())
        if g_new < gu:
            theta, gu = th, g_new
        return t

    it = 0
    while gu - gl > gap and it < max_iterations:
        it += 1
        if method == "bisection":
            feasibility(0.5 * (gl + gu))
            continue
        # Dinkelbach-type step, weights = depths at the current estimate
        g_k = gu
        ref = model.depths(theta)
        th, _, res = _level(model, g_k, norm, min_depth, backend, solver_options, t_weights=ref,
                            depth_budget=2.0 * model.num_observations, reference_depths=ref)
        solves.append(res)
        if homogeneous:  # the residuals are scale-free: renormalise to the gauge
            th = th * (min_depth / max(float(model.depths(th).min()), 1e-300))
        g_new = float(residual_norms(model, th, norm).max())
        if g_new < gu:
            theta, gu = th, g_new
        if gu - gl > gap and g_k - gu < 0.5 * gap:
            # stalled: certify gamma_upper - gap/2, or find a better point there
            it += 1
            feasibility(max(gu - 0.5 * gap, 0.5 * (gl + gu)))
    return LinfSolution(theta, gl, gu, it, solves)


def linf_units(model: ResidualModel, px_per_norm):
    """The model in reporting units: pixels if ``px_per_norm`` is given, else as is."""
    if px_per_norm is None:
        return model, "model"
    return scale_residuals(model, px_per_norm), "px"


@register("linf", LinfOptions)
def estimate_linf(model: ResidualModel, sigma: np.ndarray, options: LinfOptions, backend: SolverBackend,
                  solver_options: SolverOptions, px_per_norm: np.ndarray | None = None) -> EstimateResult:
    """L-inf estimate over all observations with the bracket [gamma_lower, gamma_upper]."""
    N = model.num_observations
    sigma = np.broadcast_to(np.asarray(sigma, float), (N,))
    scaled, units = linf_units(model, px_per_norm)
    sol = minimize_max_residual(scaled, options.norm, options.method, options.gap, options.min_depth, backend,
                                solver_options, max_iterations=options.max_iterations)
    logger.info("linf (%s, norm %s): max error in [%.6g, %.6g] %s after %d programs", options.method,
                options.norm, sol.gamma_lower, sol.gamma_upper, units, len(sol.solves))
    r = residual_norms(model, sol.theta, options.norm)
    outliers = r > sigma if options.flag_above_sigma else np.zeros(N, bool)
    info = {"method": options.method, "units": units, "gamma_lower": sol.gamma_lower,
            "gamma_upper": sol.gamma_upper, "iterations": sol.iterations, "programs": len(sol.solves)}
    if units == "px":
        info.update(gamma_lower_px=sol.gamma_lower, gamma_upper_px=sol.gamma_upper)
    return EstimateResult(theta=sol.theta, outliers=outliers, depths=model.depths(sol.theta), slack=None,
                          objective=sol.gamma_upper, solves=sol.solves, info=info)
