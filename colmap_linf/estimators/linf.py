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

The certificate (level programs). If the level program at ``gamma`` has ``t* > 0`` no
placement with every depth >= min_depth reaches max error ``gamma``; if
``t* <= 0`` then still ``gamma* >= gamma + t*/min_depth`` (take the optimum
theta*: every f_p(theta*) - gamma g_p(theta*) <= (gamma* - gamma) g_p(theta*),
and min_p g_p(theta*) >= min_depth). ``gamma_lower`` is the best such bound,
discounted by the solver tolerance. Units: pixels when the caller passes the
per-observation pixel scale ``px_per_norm`` (``clean`` does), else the model's
own units.

Bisection on the ``fast`` backend (norms "inf" and "1", a model with the
structure hints ``obs_point`` / ``obs_frame`` and no rig scale column; see
:func:`uses_slack_lp`): ``P_gamma`` is feasible iff the L1-slack LP (9) with
``sigma_p = gamma``, weights 1, has optimum 0, and that LP is the one ``fast``
exploits (the level program's shared ``t`` is not). Each observation's
residual rows are scaled by ``k_p`` (1 / their largest entry, i.e. normalized
units; the same feasibility problem with ``sigma_p = gamma k_p``). The LP at
``gamma`` decides:

* feasible, when its ``theta`` has max error <= gamma: an exact witness
  (``gamma_upper`` is always the max error of a returned theta);
* infeasible, when a lower bound on its optimum exceeds ``10 tol (1 + bound)``
  (``tol`` = ``SolverOptions.tolerance``): then ``gamma_lower = gamma``, no
  theta with depths >= min_depth reaches max error gamma.

The fast solver decides the level itself and stops as soon as it can
(``SolverOptions.objective_target = 0``, see ``colmap_linf.solvers.fast_ipm``):
``BELOW_TARGET`` with a primal witness (the iterate's theta, its slacks
completed to the cheapest feasible ones, all zero, every row holding with a
margin of 1e-12 (1 + max|b|)), or ``ABOVE_TARGET`` with a dual feasible point
(``y >= 0``, ``w + A_s'y >= 0``, ``||A_theta'y||_inf <= 1e-3 tol``, obtained
from the iterate by a ``y^2``-weighted projection) whose objective ``-b.y``
is the bound. Before (2026-12-12) the LP was solved to optimality and the
optimum itself was compared with the margin (Clarabel's or fast's, with a
dual residual up to ``2 tol``); that path remains for the first LP (at 0) and
for LPs solved on Clarabel. Near ``gamma*`` the bound is small (the optimum
is about ``(gamma* - gamma) min_depth min_p k_p``, ~1e-3 x the distance in px
on the dinosaur and the 45k scene): levels closer than ~1e-4 px to
``gamma*`` can stay undecided (fast then reports ``ITERATION_LIMIT`` after
``SLACK_MAX_ITERATIONS`` without falling back).

Levels (``LEVELS = "secant"``): the midpoint until two infeasible levels are
certified, then the zero of the secant through the two highest ``(gamma,
lower bound)`` pairs (regula falsi on the bounds; at least ``SECANT_MIN_STEP``
of the bracket above ``gamma_lower``), a witness sought at that zero + 0.5
gap, and the bracket closed from below at ``gamma_upper - 0.9 gap``. Any
level choice keeps the certificate: only the decided levels move the bracket.
A level fast leaves undecided is close to ``gamma*``: the next level is
midway between it and ``gamma_upper`` (a witness, usually, so that the
closing level moves away from ``gamma*``); after ``MAX_MOVES`` such levels
Clarabel solves the slack LP to optimality (the old rule), and a level that
is still undecided (within the solver's accuracy of gamma*) goes to the level
program on Clarabel with the certificate above.

A feasible slack LP gives no bound below gamma (there is no ``t*``), so
``gamma_lower`` rises only at certified infeasible levels. Each slack LP
starts from the previous decided iterate (``SolverOptions.initial_x``).
Dinkelbach and norm "2" keep the level programs (on Clarabel when the backend
is ``fast``).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

from ..errors import SolverError
from ..log import logger
from ..problem import ResidualModel, build_slack_lp
from ..problem.feasibility import build_level_program, check_norm, numerator_norms, residual_norms, scale_residuals
from ..solvers import SolverBackend, SolverOptions, SolverStatus, solve_decision, solve_program
from .base import EstimateResult, register

METHODS = ("bisection", "dinkelbach")
SLACK_MARGIN = 10.0  # the slack LP certifies infeasibility when its optimum exceeds 10 x the gap tolerance
WARM_START = True  # start each slack LP of a bisection from the previous solution (SolverOptions.initial_x)
LEVELS = "secant"  # level choice on slack LPs: "secant" (on the certified lower bounds) or "bisection" (midpoints)
CLOSE_ABOVE = 0.5  # secant levels: a witness is sought at root + 0.5 gap (measured: closer levels fall back)
SECANT_MIN_STEP = 0.1  # secant levels: at least this fraction of the bracket above gamma_lower (regula falsi creeps)
CLOSE_BELOW = 0.9  # ... and the bracket closed from below at gamma_upper - 0.9 gap
MAX_MOVES = 2  # levels fast may leave undecided per L-inf solve; then Clarabel solves the slack LP
SLACK_MAX_ITERATIONS = 80  # per slack LP solved to optimality: fast converges in 8-50 (measured); later, Clarabel
SLACK_DECISION_MAX_ITERATIONS = 50  # per level decision: decided in 5-41 iterations (measured); then the level moves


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
    counts: dict = field(default_factory=dict)  # slack-LP decisions (fast backend): certified, witness, undecided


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


def _clarabel():
    from ..solvers import ClarabelBackend

    return ClarabelBackend()


def uses_slack_lp(model: ResidualModel, norm: str, backend: SolverBackend) -> bool:
    """Whether ``P_gamma`` is solved as the L1-slack LP on the ``fast`` solver (see the module docstring).

    Needs the structure hints (``obs_point`` / ``obs_frame``) and no rig scale column (``fast`` does not
    recognise that column's LP); norm "2" is an SOCP.
    """
    return (getattr(backend, "name", None) == "fast" and norm in ("inf", "1") and model.obs_point is not None
            and model.obs_frame is not None and model.layout.scale_column < 0)


class SlackLevels:
    """``P_gamma`` as the L1-slack LP (one slack per observation), the LP the ``fast`` solver exploits.

    Observation p's residual rows are multiplied by ``k_p`` = 1 / the largest entry of its two rows of A,
    with ``sigma_p = gamma k_p``: the same feasibility problem, in normalized units whatever the reporting
    units (measured: far fewer non-converged fast solves than with rows in pixels). ``solve(gamma)`` returns
    ``(theta, infeasible, result)``; ``infeasible`` is the certificate of the module docstring.
    """

    def __init__(self, model: ResidualModel, norm: str, min_depth: float, backend: SolverBackend,
                 solver_options: SolverOptions, warm_start: bool = True):
        rowmax = sp.csr_matrix(abs(model.A)).max(axis=1).toarray().ravel().reshape(-1, 2).max(axis=1)
        self.k = np.where(rowmax > 0, 1.0 / np.where(rowmax > 0, rowmax, 1.0), 1.0)
        self.model = scale_residuals(model, self.k)
        self.norm, self.min_depth, self.backend, self.options = norm, min_depth, backend, solver_options
        self.warm_start = warm_start
        self.undecided = False
        self.undecided_iterations = 0  # fast iterations spent on levels it left undecided (not in `solves`)
        self.x = None  # the previous solution: the next solve's warm start
        self.theta_hint = None

    def hint(self, theta: np.ndarray) -> None:
        """Warm-start the next solve from ``theta`` (with the smallest feasible slacks at its level)."""
        self.theta_hint = np.asarray(theta, float)

    def solve(self, gamma: float, decide: bool = True, clarabel: bool = False):
        """``(theta, infeasible, result)``; ``(None, False, None)`` if no backend solved the LP.

        ``decide``: stop the fast solver as soon as the level is decided (``objective_target`` 0: a primal
        witness, or a dual bound above the margin); else solve to optimality. ``self.undecided`` tells whether
        fast stopped without a decision (no fallback then); ``clarabel``: solve this LP on Clarabel instead."""
        self.undecided = False
        lp = build_slack_lp(self.model, gamma * self.k, None, self.norm, self.min_depth)
        if self.x is None and self.theta_hint is not None:
            th = self.theta_hint
            size = numerator_norms(self.model, th, self.norm)
            self.x = np.concatenate([th, np.maximum(size - gamma * self.k * self.model.depths(th), 0.0)])
        cap = SLACK_DECISION_MAX_ITERATIONS if decide else SLACK_MAX_ITERATIONS
        options = replace(self.options, max_iterations=min(self.options.max_iterations, cap),
                          initial_x=self.x if self.warm_start else None, objective_target=0.0 if decide else None)
        backend = self.backend if clarabel is False else _clarabel()
        if clarabel:
            options = replace(options, objective_target=None)
        try:
            res = solve_decision(backend, lp, options, what="L-inf feasibility LP (slack form)")
        except SolverError as exc:
            logger.debug("linf: slack LP at %.9g not solved (%s)", gamma, exc)
            self.undecided = decide and not clarabel and getattr(self.backend, "name", None) == "fast"
            self.undecided_iterations += options.max_iterations if self.undecided else 0
            return None, False, None
        self.x = res.x  # measured: warm from every decided iterate, also the dual-bound ones (fewest iterations)
        logger.debug("linf: slack LP at %.9g: %s on %s after %d iterations (objective %.3g, dual bound %s)", gamma,
                     res.status.value, res.backend, res.iterations, res.objective, res.dual_bound)
        if res.status == SolverStatus.ABOVE_TARGET:  # a dual feasible point with objective > 10 tol (1 + bound)
            return res.x[lp.info["theta"]], True, res
        obj = float(res.objective)
        return res.x[lp.info["theta"]], obj > SLACK_MARGIN * max(self.options.tolerance, 1e-12) * (1.0 + obj), res


def minimize_max_residual(model: ResidualModel, norm: str = "inf", method: str = "bisection", gap: float = 1e-3,
                          min_depth: float = 1.0, backend: SolverBackend | None = None,
                          solver_options: SolverOptions | None = None, theta0: np.ndarray | None = None,
                          max_iterations: int = 100, warm_start: bool = WARM_START,
                          levels: str = LEVELS) -> LinfSolution:
    """Minimise ``max_p ||r_p(theta)||_norm`` over depths >= min_depth; see the module docstring."""
    from ..solvers import ClarabelBackend

    norm = check_norm(norm)
    if method not in METHODS:
        raise ValueError(f"L-inf method {method!r} is not one of {', '.join(METHODS)}")
    backend = backend or ClarabelBackend()
    solver_options = solver_options or SolverOptions()
    # bisection on fast: every P_gamma as the slack LP. Dinkelbach keeps the level programs throughout (its
    # certification step too: its point, not only its bound, decides e.g. sh's residual support set)
    slack = SlackLevels(model, norm, min_depth, backend, solver_options, warm_start) \
        if method == "bisection" and uses_slack_lp(model, norm, backend) else None
    # the level programs (one shared t) are not the fast solver's LP: they go to Clarabel directly
    level_backend = ClarabelBackend() if getattr(backend, "name", None) == "fast" else backend
    solves = []
    # Step 1-2: a cheirality-feasible start (min max numerator, or the L1 fit at sigma = 0), gamma_l = 0,
    # gamma_u = C(theta)
    if theta0 is None:
        theta0, _, res = slack.solve(0.0, decide=False) if slack is not None else (None, False, None)
        if theta0 is None:
            theta0, _, res = _level(model, 0.0, norm, min_depth, level_backend, solver_options)
        solves.append(res)
    elif slack is not None:
        slack.hint(theta0)
    theta = theta0
    gu = float(residual_norms(model, theta, norm).max())
    gl = 0.0
    homogeneous = not np.any(model.b) and not np.any(model.d)
    counts = {"slack_lps": 0, "certified_infeasible": 0, "witness_feasible": 0, "undecided": 0,
              "fast_undecided": 0}
    moved = []  # levels fast could not decide (close to gamma*): the next level moves away from them

    def level_program(gamma):
        nonlocal gl
        th, t, res = _level(model, gamma, norm, min_depth, level_backend, solver_options, t_lower=-gamma * min_depth)
        solves.append(res)
        gl = max(gl, _lower_from_level(gamma, t, _tolerance(solver_options, gamma, min_depth), min_depth))
        return th

    def feasibility(gamma):
        nonlocal theta, gu, gl
        if slack is None:
            th = level_program(gamma)
        else:
            th, infeasible, res = slack.solve(gamma)
            if slack.undecided:
                counts["fast_undecided"] += 1
                if counts["fast_undecided"] <= MAX_MOVES:  # gamma is within the solver's reach of gamma*: move
                    moved.append(gamma)
                    return
                th, infeasible, res = slack.solve(gamma, decide=False, clarabel=True)  # last resort
            if res is not None:
                solves.append(res)
                counts["slack_lps"] += 1
            g_th = float(residual_norms(model, th, norm).max()) if th is not None else np.inf
            if g_th <= gamma:  # theta is a witness: P_gamma is feasible
                counts["witness_feasible"] += 1
            elif infeasible:
                counts["certified_infeasible"] += 1
                gl = max(gl, gamma)
                lower_bound = res.dual_bound if res.dual_bound is not None else res.objective
                below.append((gamma, float(lower_bound)))
            else:  # no witness, no certificate (gamma within the solver's accuracy of gamma*)
                counts["undecided"] += 1
                logger.debug("linf: slack LP at %.9g undecided (max error %.9g); level program", gamma, g_th)
                if g_th < gu:
                    theta, gu = th, g_th
                th = level_program(gamma)
        g_new = float(residual_norms(model, th, norm).max())
        if g_new < gu:
            theta, gu = th, g_new

    below = []  # certified infeasible levels (gamma, lower bound on the slack LP's optimum there)

    def next_level():
        """Midpoint, or (slack LPs, ``levels == "secant"``) the secant root of the slack LP's lower bounds."""
        mid = 0.5 * (gl + gu)
        if moved:  # fast could not decide `h`, which is then very close to gamma*: midway between h and gu
            h = moved.pop()  # (usually a witness: gu comes down, and the closing level gu - 0.9 gap with it)
            level = 0.5 * (h + gu)
            return level if gl < level < gu else mid
        if slack is None or levels != "secant" or len(below) < 2:
            return mid
        (g1, b1), (g2, b2) = sorted(below)[-2:]
        if not (b1 > b2 > 0 and g2 > g1):
            return mid
        root = g2 + b2 * (g2 - g1) / (b1 - b2)  # the secant's zero: below gamma* when the bound is convex
        if root - gl < 0.25 * gap:  # the root is at gl: close the bracket from below
            level = gl + 0.5 * gap
        elif root + CLOSE_ABOVE * gap < gu - gap:  # just above the predicted optimum: a witness there
            level = max(root + CLOSE_ABOVE * gap, gl + SECANT_MIN_STEP * (gu - gl))
        elif gu - gl <= 2.0 * gap:  # the optimum is near gu: close from below, as far from gamma* as the gap allows
            level = gu - CLOSE_BELOW * gap
        else:  # the secant points at gu although the bracket is wide: bisect
            level = mid
        return level if gl < level < gu else mid

    it = 0
    while gu - gl > gap and it < max_iterations:
        it += 1
        if method == "bisection":
            feasibility(next_level())
            continue
        # Dinkelbach-type step, weights = depths at the current estimate
        g_k = gu
        ref = model.depths(theta)
        th, _, res = _level(model, g_k, norm, min_depth, level_backend, solver_options, t_weights=ref,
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
    if slack is not None:
        counts["undecided_iterations"] = slack.undecided_iterations
        logger.debug("linf: %s", counts)
    return LinfSolution(theta, gl, gu, it, solves, counts if slack is not None else {})


def program_counts(sol: LinfSolution) -> dict:
    """The slack-LP decision counts and the programs per backend, as scalars (for the component record)."""
    out = {k: int(v) for k, v in sol.counts.items()}
    out["clarabel_programs"] = sum(1 for r in sol.solves if getattr(r, "backend", None) == "clarabel")
    out["fast_iterations"] = sum(int(r.iterations) for r in sol.solves if getattr(r, "backend", None) == "fast") \
        + int(sol.counts.get("undecided_iterations", 0))
    return out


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
    info.update(program_counts(sol))
    return EstimateResult(theta=sol.theta, outliers=outliers, depths=model.depths(sol.theta), slack=None,
                          objective=sol.gamma_upper, solves=sol.solves, info=info)
