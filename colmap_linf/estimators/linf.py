"""``linf``: minimise the largest reprojection error, with a certified bracket.

Dalalyan & Keriven [1]_, section 3: ``min_theta max_p ||r_p(theta)||_s``
subject to the cheirality / scale gauge ``c_p.theta + d_p >= min_depth``, by
a sequence of convex feasibility problems at levels gamma: ``bisection`` (the
paper's algorithm [1]_, [2]_) or ``dinkelbach``, the Dinkelbach-type
iteration for generalized fractional programs (Gugat's method, the baseline
of [3]_). The result brackets the optimum: ``gamma_lower`` is certified (no
placement with depths >= min_depth does better), ``gamma_upper`` is the max
error of the returned theta. On a backend that exploits the L1-slack LP
(``capabilities.slack_lp_structure``, the ``fast`` solver) each bisection
level is that LP, decided by a primal witness or a dual bound
(:class:`SlackLevels`); a level it leaves undecided is certified, where it
can be, on the slack LP of the observations with the largest errors (its
support set, :meth:`SlackLevels.support_certificate`). Units: pixels when
the caller passes the pixel scale ``px_per_norm``, else the model's own
units.

The design (the certificate, the slack-LP levels, the level choice) and its
measurements are in docs/linf.md.

References
----------
.. [1] A. Dalalyan and R. Keriven, "Robust estimation for an inverse problem arising in multiview
   geometry", Journal of Mathematical Imaging and Vision 43(1), 10-23, 2012.
.. [2] F. Kahl, "Multiple view geometry and the L-infinity norm", International Conference on Computer
   Vision (ICCV), pp. 1002-1009, 2005.
.. [3] A. Eriksson and M. Isaksson, "Pseudoconvex proximal splitting for L-infinity problems in multiview
   geometry", IEEE Conference on Computer Vision and Pattern Recognition (CVPR), 2014.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

from .. import progress
from ..errors import SolverError
from ..log import logger
from ..problem import ResidualModel, build_slack_lp
from ..problem.feasibility import (
    build_dinkelbach_lp,
    build_level_program,
    check_norm,
    numerator_norms,
    residual_norms,
    restrict,
    scale_residuals,
)
from ..solvers import (
    ClarabelBackend,
    SolverBackend,
    SolverOptions,
    SolverResult,
    SolverStatus,
    solve_decision,
    solve_program,
)
from .base import EstimateResult
from .options import LINF_METHODS as METHODS
from .options import LinfOptions

__all__ = ["LinfOptions", "LinfSolution", "SlackLevels", "estimate_linf", "input_start", "linf_units",
           "minimize_max_residual", "program_counts", "uses_slack_lp"]

SLACK_MARGIN = 10.0  # the slack LP certifies infeasibility when its optimum exceeds 10 x the gap tolerance
WARM_START = True  # start each slack LP of a bisection from the previous solution (SolverOptions.initial_x)
LEVELS = "secant"  # level choice on slack LPs: "secant" (on the certified lower bounds) or "bisection" (midpoints)
CLOSE_ABOVE = 0.5  # secant levels: a witness is sought at root + 0.5 gap (measured: closer levels fall back)
SECANT_MIN_STEP = 0.1  # secant levels: at least this fraction of the bracket above gamma_lower (regula falsi creeps)
CLOSE_BELOW = 0.9  # ... and the bracket closed from below at gamma_upper - 0.9 gap
# the secant on b^(1/p), p fitted to the last three certified levels (the slack LP's optimum falls as a power of
# gamma* - gamma: p = 2.24 on the dinosaur's dk), when each of their bounds is tight: a fast decision's dual bound
# within this factor of its iterate's objective, both ways (0.5 obj <= bound <= obj / 0.5; the iterate need not
# be primal feasible, so its objective alone bounds nothing), or a whole slack LP's optimum; never a support
# set's, a lower bound only. Early-stopped bounds far below the objective (the 45k scene: 0.016 x at 29.07) keep
# the plain secant (p = 1)
TIGHT_BOUND = 0.5
MAX_POWER = 3.0  # ... p in (1, MAX_POWER); a triple that bends more keeps p = 1 (tail_power)
MAX_MOVES = 2  # levels fast may leave undecided per L-inf solve; then Clarabel solves the slack LP
AWAY_FROM_UNDECIDED = 0.25  # a proposed level this close (x gap) to an undecided one is moved ...
STEP_FROM_UNDECIDED = 0.45  # ... to this distance (x gap) from it, above when the bracket has more room there
SLACK_MAX_ITERATIONS = 80  # per slack LP solved to optimality: fast converges in 8-50 (measured); later, Clarabel
# (a Dinkelbach step in slack form: 19-68 on the 45k and test scenes, measured; one that reaches this cap ends
# without Clarabel, on its last primal-feasible iterate if it has one: SlackLevels.dinkelbach_step)
# an undecided level is certified on the slack LP of this many observations with the largest errors (docs/linf.md;
# measured on the blind dinosaur: 16 and 32 miss the support set, 64 and 128 give 6.6e-7, 256 7.86e-7 of the
# LP's 7.83e-7, in 0.03 s: results/linf_levels/2026-12-18-session9/support_sizes.md)
SUPPORT_SIZES = (256, 2048)
DEPTH_BUDGET = 2.0  # a Dinkelbach step keeps sum_p depth_p / depth_p(theta_k) <= this x N (a bounded step)
SLACK_DECISION_MAX_ITERATIONS = 50  # per level decision: decided in 5-41 iterations (measured); then the level moves


@dataclass
class LinfSolution:
    """Result of one L-inf solve (units of the model it was given)."""

    theta: np.ndarray
    gamma_lower: float  # certificate: no theta with depths >= min_depth has max error below this
    gamma_upper: float  # max error of theta
    iterations: int
    solves: list = field(default_factory=list)
    counts: dict = field(default_factory=dict)  # slack-LP decisions (fast backend): certified, witness, undecided


@dataclass(frozen=True)
class LevelSolve:
    """The level program ``min t`` at one gamma: its theta, its optimum ``t`` (feasible iff t <= 0)."""

    theta: np.ndarray
    t: float
    result: SolverResult


@dataclass(frozen=True)
class LevelDecision:
    """One slack LP at a level (:meth:`SlackLevels.solve`); all None / False if no backend solved it."""

    theta: np.ndarray | None
    infeasible: bool  # certified: no theta with depths >= min_depth reaches the level
    result: SolverResult | None
    subset: bool = False  # decided on a subset of the observations (the support set): its optimum bounds the
    # whole slack LP's from below only


def _tolerance(solver_options: SolverOptions, gamma: float, min_depth: float) -> float:
    """Safety margin on t* for the solver's own accuracy."""
    return 10.0 * max(solver_options.tolerance, 1e-9) * (1.0 + abs(gamma) * min_depth)


def _level(model, gamma, norm, min_depth, backend, solver_options, **kw) -> LevelSolve:
    prog = build_level_program(model, gamma, norm, min_depth, **kw)
    res = solve_program(backend, prog, solver_options, what="L-inf feasibility program")
    x = res.x
    return LevelSolve(x[prog.info["theta"]], float(x[prog.info["t"]]), res)


def _lower_from_level(gamma: float, t: float, tol: float, min_depth: float) -> float:
    if t - tol > 0:
        return gamma  # infeasible at gamma
    return max(0.0, gamma + (t - tol) / min_depth)


def uses_slack_lp(model: ResidualModel, norm: str, backend: SolverBackend) -> bool:
    """Whether ``P_gamma`` is solved as the L1-slack LP: the backend exploits that LP (docs/linf.md).

    Needs ``backend.capabilities.slack_lp_structure`` and the structure hints (``obs_point`` / ``obs_frame``;
    a rig scale column is fine: ``fast`` eliminates it as the border of its Schur system); norm "2" is an SOCP.
    """
    return (backend.capabilities.slack_lp_structure and norm in ("inf", "1") and model.obs_point is not None
            and model.obs_frame is not None)


class SlackLevels:
    """``P_gamma`` as the L1-slack LP (one slack per observation), the LP the ``fast`` solver exploits.

    Observation p's residual rows are multiplied by ``k_p`` = 1 / the largest entry of its two rows of A,
    with ``sigma_p = gamma k_p``: the same feasibility problem, in normalized units whatever the reporting
    units (measured: far fewer non-converged fast solves than with rows in pixels). ``solve(gamma)`` returns
    a :class:`LevelDecision`; ``infeasible`` is the certificate of docs/linf.md.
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
        self.layout_cache = {}  # shared by the levels' LPs (SlackBlocks.layout_cache): fast lays them out once

    def hint(self, theta: np.ndarray) -> None:
        """Warm-start the next solve from ``theta`` (with the smallest feasible slacks at its level)."""
        self.theta_hint = np.asarray(theta, float)

    def solve(self, gamma: float, decide: bool = True, clarabel: bool = False) -> LevelDecision:
        """The slack LP at ``gamma``; ``LevelDecision(None, False, None)`` if no backend solved it.

        ``decide``: stop the solver as soon as the level is decided (``objective_target`` 0: a primal
        witness, or a dual bound above the margin); else solve to optimality. ``self.undecided`` tells whether
        a deciding backend stopped without a decision (no fallback then); ``clarabel``: solve this LP on
        Clarabel instead."""
        self.undecided = False
        lp = build_slack_lp(self.model, gamma * self.k, None, self.norm, self.min_depth, self.layout_cache)
        if self.x is None and self.theta_hint is not None:
            th = self.theta_hint
            size = numerator_norms(self.model, th, self.norm)
            self.x = np.concatenate([th, np.maximum(size - gamma * self.k * self.model.depths(th), 0.0)])
        cap = SLACK_DECISION_MAX_ITERATIONS if decide else SLACK_MAX_ITERATIONS
        options = replace(self.options, max_iterations=min(self.options.max_iterations, cap),
                          initial_x=self.x if self.warm_start else None, objective_target=0.0 if decide else None)
        backend = self.backend if clarabel is False else ClarabelBackend()
        if clarabel:
            options = replace(options, objective_target=None)
        try:
            res = solve_decision(backend, lp, options, what="L-inf feasibility LP (slack form)")
        except SolverError as exc:
            logger.debug("linf: slack LP at %.9g not solved (%s)", gamma, exc)
            self.undecided = decide and not clarabel and self.backend.capabilities.objective_target
            self.undecided_iterations += options.max_iterations if self.undecided else 0
            return LevelDecision(None, False, None)
        self.x = res.x  # measured: warm from every decided iterate, also the dual-bound ones (fewest iterations)
        logger.debug("linf: slack LP at %.9g: %s on %s after %d iterations (objective %.3g, dual bound %s)", gamma,
                     res.status.value, res.backend, res.iterations, res.objective, res.dual_bound)
        if res.status == SolverStatus.ABOVE_TARGET:  # a dual feasible point with objective > 10 tol (1 + bound)
            return LevelDecision(res.x[lp.info["theta"]], True, res)
        obj = float(res.objective)
        return LevelDecision(res.x[lp.info["theta"]],
                             obj > SLACK_MARGIN * max(self.options.tolerance, 1e-12) * (1.0 + obj), res)

    def dinkelbach_step(self, gamma: float, theta: np.ndarray, depth_budget: float) -> LevelSolve | None:
        """The Dinkelbach-type step at ``gamma`` from ``theta`` (weights: its depths) as the slack-structured LP
        the backend exploits (:func:`~colmap_linf.problem.feasibility.build_dinkelbach_lp`: the level ``t`` a
        border column, the depth budget a dense row), warm from ``theta`` with ``t = 0``; in these rows'
        units ``t`` is that of the level program. A step ``fast`` does not solve (next to the optimum it is nearly
        degenerate) returns its last iterate when that is primal feasible (its result not ``ok``), else None."""
        ref = self.model.depths(theta)
        lp = build_dinkelbach_lp(self.model, gamma * self.k, ref * self.k, self.min_depth, self.norm, depth_budget,
                                 ref)
        x0 = np.concatenate([theta, [0.0], np.zeros(self.model.num_observations)]) if self.warm_start else None
        options = replace(self.options, max_iterations=min(self.options.max_iterations, SLACK_MAX_ITERATIONS),
                          initial_x=x0, objective_target=None, fallback=False)
        res = self.backend.solve(lp, options)
        progress.step(f"Dinkelbach step (slack form) ({res.backend}, {res.iterations} iterations)")
        if not res.status.ok:  # next to the optimum the step is nearly degenerate: the caller checks the bracket
            logger.debug("linf: Dinkelbach step at %.9g not solved on %s (%s)", gamma, res.backend, res.message)
            if res.x is None:
                self.undecided_iterations += res.iterations
                return None
        return LevelSolve(res.x[lp.info["model_theta"]], float(res.x[lp.info["t"]]), res)

    def support_certificate(self, gamma: float, theta: np.ndarray) -> LevelDecision:
        """Certify ``gamma`` infeasible on a few observations: the slack LP of the SUPPORT_SIZES observations with
        the largest errors at ``theta`` (relative to their level), on Clarabel. Its optimum is a lower bound on
        the whole slack LP's (dropping observations drops terms of its objective and rows of its constraints),
        so above the margin it certifies the level; only a solve to Clarabel's full accuracy (``OPTIMAL``, not
        ``ALMOST_OPTIMAL``) counts, the margin being 1e-7 against optima near 1e-6. ``LevelDecision(theta, False,
        None)`` when no size certifies it."""
        ratio = residual_norms(self.model, theta, self.norm) / self.k
        order = np.argsort(-ratio, kind="stable")
        margin = SLACK_MARGIN * max(self.options.tolerance, 1e-12)
        options = replace(self.options, initial_x=None, objective_target=None)
        for size in SUPPORT_SIZES:
            if size >= len(order):
                break
            mask = np.zeros(len(order), bool)
            mask[order[:size]] = True
            sub, _ = restrict(self.model, mask)
            lp = build_slack_lp(sub, gamma * self.k[mask], None, self.norm, self.min_depth)
            try:
                res = solve_decision(ClarabelBackend(), lp, options, what="L-inf feasibility LP (support set)")
            except SolverError:
                continue
            logger.debug("linf: support set of %d at %.9g: objective %.3g", size, gamma, res.objective)
            if res.status == SolverStatus.OPTIMAL and res.objective > margin * (1.0 + res.objective):
                return LevelDecision(theta, True, res, subset=True)
        return LevelDecision(theta, False, None)


def tail_power(points) -> float:
    """The power p in (1, MAX_POWER) that makes ``b^(1/p)`` of three certified levels ``(gamma, b)`` (gamma
    increasing, b decreasing) collinear in gamma, else 1: the slack LP's optimum near gamma* taken as
    ``c (gamma* - gamma)^p``. 1 when the points are not so ordered, already collinear or concave, or bend more
    than MAX_POWER allows (no power fits them: on a small test scene, seed 5, the clamped p = 3 put the next
    level 1.5 px above gamma*).

    On the dinosaur's ``dk`` (its step 2, sigma 0.5 px) the certified bounds were 0.153, 0.0159, 0.00941 at
    0.3123, 0.4684, 0.4869 (p = 2.24): the plain secant then crept up from below through seven more infeasible
    levels before its first witness (each root below gamma* = 0.5566); the secant on b^(1/p) proposed 0.5581,
    a witness just above gamma*."""
    (g1, b1), (g2, b2), (g3, b3) = points
    if not (g1 < g2 < g3 and b1 > b2 > b3 > 0):
        return 1.0

    def bend(p):  # slope of the first pair minus that of the second: < 0 while b^(1/p) is still convex
        y1, y2, y3 = b1 ** (1.0 / p), b2 ** (1.0 / p), b3 ** (1.0 / p)
        return (y2 - y1) / (g2 - g1) - (y3 - y2) / (g3 - g2)

    lo, hi = 1.0, MAX_POWER
    if bend(lo) >= 0 or bend(hi) <= 0:
        return 1.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if bend(mid) < 0 else (lo, mid)
    return 0.5 * (lo + hi)


class _Search:
    """The state of one L-inf solve: the bracket ``[gl, gu]``, the best ``theta``, the programs solved."""

    def __init__(self, model: ResidualModel, norm: str, gap: float, min_depth: float, slack: SlackLevels | None,
                 level_backend: SolverBackend, solver_options: SolverOptions, levels: str):
        self.model, self.norm, self.gap, self.min_depth = model, norm, gap, min_depth
        self.slack, self.level_backend, self.solver_options, self.levels = slack, level_backend, solver_options, levels
        self.solves = []
        self.theta, self.gu, self.gl = None, np.inf, 0.0
        self.counts = {"slack_lps": 0, "certified_infeasible": 0, "witness_feasible": 0, "undecided": 0,
                       "fast_undecided": 0, "next_to_undecided": 0, "support_certified": 0, "step_witness": 0}
        self.moved = []  # levels fast could not decide (close to gamma*): the next level moves away from them
        self.undecided_levels = []  # every such level: later levels keep AWAY_FROM_UNDECIDED gap from them
        self.below = []  # certified infeasible levels (gamma, lower bound on the slack LP's optimum there)
        self.tight = set()  # ... those whose bound is tight (TIGHT_BOUND; the power fit uses only these)
        self.closing = None  # the level last proposed to close the bracket from below (the secant put gamma* there)
        self.closing_missed = False  # ... and it was not certified: bisect once before closing that way again

    def max_error(self, theta) -> float:
        return float(residual_norms(self.model, theta, self.norm).max())

    def start(self, theta0: np.ndarray | None) -> None:
        """Steps 1-2: a cheirality-feasible start (``theta0``, e.g. the input placement: :func:`input_start`;
        else min max numerator, or the L1 fit at sigma = 0), gl = 0, gu = C(theta)."""
        if theta0 is None:
            first = self.slack.solve(0.0, decide=False) if self.slack is not None else LevelDecision(None, False, None)
            theta0, res = first.theta, first.result
            if theta0 is None:
                level = _level(self.model, 0.0, self.norm, self.min_depth, self.level_backend, self.solver_options)
                theta0, res = level.theta, level.result
            self.solves.append(res)
        elif self.slack is not None:
            self.slack.hint(theta0)
        self.theta = theta0
        self.gu = self.max_error(self.theta)
        self.gl = 0.0

    def level_program(self, gamma: float) -> np.ndarray:
        """The level program at ``gamma`` (its certificate raises ``gl``); returns its theta."""
        md = self.min_depth
        level = _level(self.model, gamma, self.norm, md, self.level_backend, self.solver_options, t_lower=-gamma * md)
        self.solves.append(level.result)
        self.gl = max(self.gl, _lower_from_level(gamma, level.t, _tolerance(self.solver_options, gamma, md), md))
        return level.theta

    def improve(self, theta: np.ndarray) -> None:
        """Keep ``theta`` if its max error is below ``gu``."""
        g_new = self.max_error(theta)
        if g_new < self.gu:
            self.theta, self.gu = theta, g_new

    def feasibility(self, gamma: float) -> None:
        """Decide level ``gamma``: move the bracket, keep a better theta."""
        if self.slack is None:
            self.improve(self.level_program(gamma))
            return
        decision = self.decide(gamma)
        if decision is None:  # fast left it undecided and no support set certified it: move away from it
            return
        th, res = decision.theta, decision.result
        if res is not None:
            self.solves.append(res)
            self.counts["slack_lps"] += 1
        g_th = self.max_error(th) if th is not None else np.inf
        if g_th <= gamma:  # theta is a witness: P_gamma is feasible
            self.counts["witness_feasible"] += 1
            self.closing_missed = gamma == self.closing
        elif decision.infeasible:
            self.counts["certified_infeasible"] += 1
            self.gl = max(self.gl, gamma)
            self.closing_missed = False
            lower_bound = res.dual_bound if res.dual_bound is not None else res.objective
            self.below.append((gamma, float(lower_bound)))
            if not decision.subset and (res.dual_bound is None or TIGHT_BOUND * res.objective <= res.dual_bound
                                        <= res.objective / TIGHT_BOUND):
                self.tight.add(gamma)
        else:  # no witness, no certificate (gamma within the solver's accuracy of gamma*)
            self.closing_missed = gamma == self.closing  # a closing level that did not certify: bisect once
            self.counts["undecided"] += 1
            logger.debug("linf: slack LP at %.9g undecided (max error %.9g); level program", gamma, g_th)
            if g_th < self.gu:
                self.theta, self.gu = th, g_th
            th = self.level_program(gamma)
        self.improve(th)

    def decide(self, gamma: float) -> LevelDecision | None:
        """The slack LP at ``gamma`` on fast; where fast is undecided (or would be: :meth:`next_to_undecided`) the
        support-set certificate, then a witness from a Dinkelbach step (:meth:`step_witness`), then a move (None:
        MAX_MOVES per solve), then Clarabel on the whole LP."""
        near = self.next_to_undecided(gamma)  # next_level's move away from one undecided level landed next to one
        decision = None if near else self.slack.solve(gamma)
        if decision is not None and not self.slack.undecided:
            return decision
        support = self.slack.support_certificate(gamma, self.theta)
        if support.infeasible:
            self.counts["support_certified"] += 1
            return support
        witness = None if near else self.step_witness(gamma)  # next to an undecided level: Clarabel at once
        if witness is not None:
            return witness
        if near:
            self.counts["next_to_undecided"] += 1
            return self.slack.solve(gamma, decide=False, clarabel=True)  # fast would leave it undecided too
        self.counts["fast_undecided"] += 1
        self.undecided_levels.append(gamma)
        if self.counts["fast_undecided"] <= MAX_MOVES:  # gamma is within the solver's reach of gamma*: move
            self.moved.append(gamma)
            return None
        return self.slack.solve(gamma, decide=False, clarabel=True)  # last resort

    def step_witness(self, gamma: float) -> LevelDecision | None:
        """A witness for a level neither ``fast`` nor the support set decided: the Dinkelbach step at ``gamma`` from
        the best theta (``SlackLevels.dinkelbach_step``, on ``fast``), whose theta is one when its max error is
        <= gamma (it cannot certify infeasibility: the depth budget restricts it). bridge_drone_outdoor's
        bisection: `fast` found no witness at levels 0.1-0.33 px above gamma* within 50 iterations, and 13 programs
        went to Clarabel (335 s); with this step, one witness, none on Clarabel, 8.9 s in process (session 10).
        None for a rig model (its scale column is fast's border already) or without a witness."""
        if self.slack.model.layout.scale_column >= 0:
            return None
        step = self.slack.dinkelbach_step(gamma, self.theta, DEPTH_BUDGET * self.model.num_observations)
        if step is None or not self.max_error(step.theta) <= gamma:
            return None
        self.counts["step_witness"] += 1
        return LevelDecision(step.theta, False, step.result)

    def next_to_undecided(self, gamma: float) -> bool:
        """Whether ``gamma`` lies within AWAY_FROM_UNDECIDED gap of a level fast left undecided (``next_level``
        moves away from each such level, and can land next to another: the dinosaur's blind ``linf`` was sent
        back to its first undecided level, and fast spent 50 more iterations there before Clarabel)."""
        return any(abs(gamma - h) < AWAY_FROM_UNDECIDED * self.gap for h in self.undecided_levels)

    def next_level(self) -> float:
        """Midpoint, or (slack LPs, ``levels == "secant"``) the secant root of the slack LP's lower bounds, moved
        STEP_FROM_UNDECIDED gap away from each level fast left undecided that it is within AWAY_FROM_UNDECIDED
        gap of (the result can still be next to one: :meth:`next_to_undecided`)."""
        level = self._proposed_level()
        for h in self.undecided_levels:  # as close to gamma* as h: as undecidable (the secant proposes h again)
            if abs(level - h) < AWAY_FROM_UNDECIDED * self.gap:
                up, down = h + STEP_FROM_UNDECIDED * self.gap, h - STEP_FROM_UNDECIDED * self.gap
                level = up if (up < self.gu and self.gu - h > h - self.gl) or down <= self.gl else down
        return level if self.gl < level < self.gu else 0.5 * (self.gl + self.gu)

    def _proposed_level(self) -> float:
        gl, gu, gap = self.gl, self.gu, self.gap
        mid = 0.5 * (gl + gu)
        if self.moved:  # fast could not decide `h`, which is then very close to gamma*: a witness just above it
            h = self.moved.pop()  # (gu comes down to within STEP_FROM_UNDECIDED gap of h, then the closing level
            level = min(0.5 * (h + gu), h + STEP_FROM_UNDECIDED * gap)  # gu - 0.9 gap is about as far below it)
            return level if gl < level < gu else mid
        if self.slack is None or self.levels != "secant" or len(self.below) < 2:
            return mid
        below = sorted(self.below)
        (g1, b1), (g2, b2) = below[-2:]
        if not (b1 > b2 > 0 and g2 > g1):
            return mid
        if len(below) >= 3 and all(g in self.tight for g, _ in below[-3:]):
            p = tail_power(below[-3:])
            b1, b2 = b1 ** (1.0 / p), b2 ** (1.0 / p)
        # the secant's zero: below gamma* when the bound (or b^(1/p)) is convex; the power secant's can lie above
        # it: then the level has a witness and, when it was the closing level, the midpoint follows once
        root = g2 + b2 * (g2 - g1) / (b1 - b2)
        if root - gl < 0.25 * gap:  # the root is at gl: close the bracket from below
            level = gl + 0.5 * gap
        elif root + CLOSE_ABOVE * gap < gu - gap:  # just above the predicted optimum: a witness there
            level = max(root + CLOSE_ABOVE * gap, gl + SECANT_MIN_STEP * (gu - gl))
        elif gu - gl <= 2.0 * gap or not self.closing_missed:
            # gamma* is within 1.5 gap of gu (the secant's zero is below gamma* when the bound is convex), also
            # when the bracket is still wide: close it from below, as far from gamma* as the gap allows
            level = self.closing = gu - CLOSE_BELOW * gap
        else:  # the last closing level was not certified (gamma* lies further below it): bisect once
            level = mid
        return level if gl < level < gu else mid

    def dinkelbach_step(self, homogeneous: bool) -> int:
        """One Dinkelbach-type step (weights = depths at the current estimate). When it stalls (an improvement
        below gap/2, also from an unsolved slack-form step's last primal-feasible iterate), or the slack-form step
        gave no point, one feasibility problem (at :meth:`check_level`) certifies the bracket or finds a better
        point. Returns the extra programs (0, 1)."""
        g_k = self.gu
        th = self.dinkelbach_theta(homogeneous)
        if th is not None:
            self.improve(th)
        if self.gu - self.gl > self.gap and (th is None or g_k - self.gu < 0.5 * self.gap):
            if self.slack is not None:  # warm from the best point, not from the last slack LP
                self.slack.x = None
                self.slack.hint(self.theta)
            self.feasibility(self.check_level())
            return 1
        return 0

    def check_level(self) -> float:
        """The level of a stalled Dinkelbach step's feasibility check: ``gu - CLOSE_BELOW gap``, as far below
        ``gu`` as still closes the bracket (the iterate is within about the last improvement of gamma*, and
        ``fast`` leaves levels within ~1e-4 px of gamma* undecided: at ``gu - gap/2`` on the 45k scene it did),
        stepped STEP_FROM_UNDECIDED gap down from a level it left undecided; the midpoint where that is higher."""
        level = self.gu - CLOSE_BELOW * self.gap
        for h in self.undecided_levels:
            if abs(level - h) < AWAY_FROM_UNDECIDED * self.gap:
                level = h - STEP_FROM_UNDECIDED * self.gap
        return max(level, 0.5 * (self.gl + self.gu))

    def dinkelbach_theta(self, homogeneous: bool) -> np.ndarray | None:
        """The step's theta (renormalised to the gauge for scale-free residuals), or None when the slack-form
        step was not solved."""
        g_k, budget = self.gu, DEPTH_BUDGET * self.model.num_observations
        if self.slack is not None:  # a backend that exploits the slack LP: the step in that LP's structure
            self.counts["dinkelbach_steps"] = self.counts.get("dinkelbach_steps", 0) + 1
            level = self.slack.dinkelbach_step(g_k, self.theta, budget)
            if level is None or not level.result.status.ok:
                self.counts["dinkelbach_unsolved"] = self.counts.get("dinkelbach_unsolved", 0) + 1
            if level is None:
                return None
        else:
            ref = self.model.depths(self.theta)
            level = _level(self.model, g_k, self.norm, self.min_depth, self.level_backend, self.solver_options,
                           t_weights=ref, depth_budget=budget, reference_depths=ref)
        self.solves.append(level.result)
        th = level.theta
        if homogeneous:  # the residuals are scale-free: renormalise to the gauge
            th = th * (self.min_depth / max(float(self.model.depths(th).min()), 1e-300))
        return th


def minimize_max_residual(model: ResidualModel, norm: str = "inf", method: str = "bisection", gap: float = 1e-3,
                          min_depth: float = 1.0, backend: SolverBackend | None = None,
                          solver_options: SolverOptions | None = None, theta0: np.ndarray | None = None,
                          max_iterations: int = 100, warm_start: bool = WARM_START,
                          levels: str = LEVELS) -> LinfSolution:
    """Minimise ``max_p ||r_p(theta)||_norm`` over depths >= min_depth; see the module docstring."""
    norm = check_norm(norm)
    if method not in METHODS:
        raise ValueError(f"L-inf method {method!r} is not one of {', '.join(METHODS)}")
    backend = backend or ClarabelBackend()
    solver_options = solver_options or SolverOptions()
    # on a backend that exploits the slack LP every P_gamma is the slack LP, and a Dinkelbach step the LP of
    # build_dinkelbach_lp (t a border column: not with a rig model's scale column, which is one already)
    slack = SlackLevels(model, norm, min_depth, backend, solver_options, warm_start) \
        if uses_slack_lp(model, norm, backend) and (method == "bisection" or model.layout.scale_column < 0) else None
    # the level programs (one shared t) are not the slack LP such a backend exploits: they go to Clarabel directly
    level_backend = ClarabelBackend() if backend.capabilities.slack_lp_structure else backend
    search = _Search(model, norm, gap, min_depth, slack, level_backend, solver_options, levels)
    search.start(theta0)
    homogeneous = not np.any(model.b) and not np.any(model.d)
    it = 0
    while search.gu - search.gl > gap and it < max_iterations:
        it += 1
        if method == "bisection":
            search.feasibility(search.next_level())
        else:
            it += search.dinkelbach_step(homogeneous)
    if slack is not None:
        search.counts["undecided_iterations"] = slack.undecided_iterations
        logger.debug("linf: %s", search.counts)
    return LinfSolution(search.theta, search.gl, search.gu, it, search.solves,
                        search.counts if slack is not None else {})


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


def input_start(model: ResidualModel, min_depth: float) -> np.ndarray | None:
    """The input placement (``model.theta_input``) as the start of an L-inf solve: scaled so that its smallest
    depth is ``min_depth`` when the model is homogeneous (b = d = 0: the depth bound is a gauge), as it is when
    every depth already is >= min_depth; None when it is unknown or not finite, or a point lies at or behind a
    camera (the start program then gives one). Its max error is the first ``gamma_upper``: the input as the
    user's mapper left it, instead of one more LP (the slack LP at gamma = 0 solved to optimality; on the 45k
    scene 26 of the solve's 255 fast iterations)."""
    th = model.theta_input
    if th is None or len(th) != model.num_variables or not np.all(np.isfinite(th)):
        return None
    depths = model.depths(th)
    lowest = float(depths.min(initial=np.inf))
    if not np.isfinite(lowest) or lowest <= 0:
        return None
    if np.any(model.b) or np.any(model.d):
        return th.copy() if lowest >= min_depth else None
    th = th * (min_depth / lowest)
    for _ in range(4):  # the rescaled depths are rounded: a few ulps more until the smallest is >= min_depth
        lowest = float(model.depths(th).min())
        if lowest >= min_depth and np.all(np.isfinite(th)):
            return th
        if not lowest > 0:
            return None
        th = th * ((min_depth / lowest) * (1.0 + 4.0 * np.finfo(float).eps))
    return None  # (not reached on any model seen: the first rescaling's rounding is a few ulps)


def estimate_linf(model: ResidualModel, sigma: np.ndarray, options: LinfOptions, backend: SolverBackend,
                  solver_options: SolverOptions, px_per_norm: np.ndarray | None = None) -> EstimateResult:
    """L-inf estimate over all observations with the bracket [gamma_lower, gamma_upper], from the input
    placement when the model carries one (:func:`input_start`)."""
    N = model.num_observations
    sigma = np.broadcast_to(np.asarray(sigma, float), (N,))
    scaled, units = linf_units(model, px_per_norm)
    sol = minimize_max_residual(scaled, options.norm, options.method, options.gap, options.min_depth, backend,
                                solver_options, theta0=input_start(model, options.min_depth),
                                max_iterations=options.max_iterations)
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
