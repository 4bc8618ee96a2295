"""Every estimator's options, command-line flags and registration, in one light module.

Importing this module registers every estimator (:func:`~colmap_linf.estimators.registry.register`)
without importing its function, numpy or scipy: the function is named as ``"module:function"``
and imported on first use. Each options dataclass has a default for every field; the fields whose
values are lengths on the image (``gap``, ``gamma``, ``support_tol``) are in pixels for estimators
declared with ``pixel_units=True`` when the caller passes the pixel scale.
"""

from __future__ import annotations

from dataclasses import dataclass

from .registry import CliFlag, register

LINF_METHODS = ("bisection", "dinkelbach")
IR_INITS = ("ones", "l1", "linf")


# ---------------------------------------------------------------------------------------------------------------------
# the options


@dataclass
class L1Options:
    """Options of the ``l1`` estimator."""

    outlier_factor: float = 0.25  # outlier when slack/depth > factor * sigma (paper: 1/4)
    depth_weighted: bool = False  # second pass with weights 1/depth (section 4.3)
    norm: str = "inf"  # residual norm of one observation: "inf", "1" (LP) or "2" (SOCP, Clarabel)
    min_depth: float = 1.0  # cheirality / scale gauge: every depth >= this


@dataclass
class LinfOptions:
    """Options of the ``linf`` estimator."""

    method: str = "bisection"  # "bisection" (Dalalyan & Keriven, section 3) or "dinkelbach" (Dinkelbach/Gugat-type)
    norm: str = "inf"  # residual norm of one observation: "inf", "1" (LPs) or "2" (SOCPs)
    gap: float = 1e-3  # stop when gamma_upper - gamma_lower < gap (pixels when px_per_norm is known)
    max_iterations: int = 100  # convex programs per L-inf solve, at most
    min_depth: float = 1.0  # cheirality / scale gauge: every depth >= this
    flag_above_sigma: bool = False  # mark observations with residual > sigma as outliers (default: none)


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


@dataclass
class KKOptions:
    """Options of the ``kk`` estimator."""

    num_outliers: int = 0  # m: the presumed number of outliers
    gap: float = 1e-3  # bisection stops when the gamma bracket is narrower (pixels when px_per_norm is known)
    norm: str = "inf"  # residual norm of one observation: "inf", "1" or "2"
    min_depth: float = 1.0  # cheirality / scale gauge: every depth >= this
    slack_tol: float = 1e-5  # slack counts as positive when residual > sigma (1 + slack_tol)
    max_iterations: int = 60  # LPs of the bisection, at most
    warm_start: bool = True  # start each LP of the bisection from the previous solution (fast solver only)


@dataclass
class OlssonOptions:
    """Options of the ``olsson`` estimator."""

    norm: str = "inf"  # residual norm of one observation: "inf", "1" or "2"
    min_depth: float = 1.0  # cheirality / scale gauge: every depth >= this
    slack_tol: float = 1e-5  # slack counts as positive when residual > sigma (1 + slack_tol)
    max_cycles: int = 1000  # safety bound on the number of LPs


@dataclass
class ProxOptions:
    """Options of the ``prox`` estimator (Algorithm 1 of Eriksson & Isaksson)."""

    p: str = "inf"  # per-observation norm of the mixed (p, inf) norm: "1", "2" or "inf"
    rho0: float = 1e-3  # initial penalty, 1/pixel (paper: 1e-3)
    eta: float = 1.01  # rho_{k+1} = eta rho_k (paper: 1.01)
    eps: float = 1e-3  # stop when the L2 norms of (44) and (45) are below this (pixels)
    max_iterations: int = 3000  # hard cap on iterations of Algorithm 1
    stall_window: int = 100  # also stop when (45) holds and the best max error ...
    stall_tol: float = 1e-6  # ... improved by less than this (relative) over stall_window iterations
    x_step: str = "pycolmap"  # "pycolmap" (BA, rotations + intrinsics constant) or "numpy" (Gauss-Newton)
    x_step_iterations: int = 1  # solver iterations per x-step (paper: a single BA iteration)
    mark_above_sigma: bool = False  # mark observations with error > sigma at the end as outliers
    min_depth: float = 1e-9  # x-steps that put a point behind a camera (depth below this) are damped


@dataclass
class ShProxOptions(ProxOptions):
    """Options of ``sh-prox``: Sim-Hartley outlier removal, each L-inf solve by Algorithm 1."""

    x_step: str = "numpy"  # the removal loop changes the problem each cycle: Gauss-Newton x-step
    support_tol: float = 0.01  # remove observations with error >= (1 - support_tol) * max (the support set)
    max_removed: float = 0.5  # stop after removing this fraction of the observations
    max_cycles: int = 200  # hard cap on removal cycles
    cycle_iterations: int = 400  # Algorithm 1 iterations per cycle after the first (warm start)


# ---------------------------------------------------------------------------------------------------------------------
# the flags (a flag shared by several estimators is declared once and listed under each; its help is the first one)

_LINF = (
    CliFlag("--linf-method", "method", str,
            "L-inf solver: bisection (paper, section 3; slack LPs on --solver fast) or dinkelbach (fewer programs, "
            "each dearer; on --solver fast as slack-structured LPs)", choices=LINF_METHODS),
    CliFlag("--gap", "gap", float, "L-inf stopping gap gamma_upper - gamma_lower, pixels (default 1e-3)"),
)
_IR = (
    CliFlag("--init", "init", str, "IR-LP/IR-QP start: ones (s0 = 1), l1 or linf", choices=IR_INITS),
    CliFlag("--ir-gamma", "gamma", float, "IR-LP/IR-QP gamma of w = 1/(s + gamma), pixels (default 0.01)"),
    CliFlag("--ir-iterations", "max_iterations", int, "IR-LP/IR-QP iterations L (default 25)"),
)
_FLAG_ABOVE = "linf, prox: remove observations whose residual exceeds sigma (default: remove none)"
_SUPPORT_TOL = ("sh: the support set is taken at the level max - this, pixels (default 0.01); sh-prox: errors >= "
                "(1 - this) x max, a fraction (default 0.01)")
_PROX = (
    CliFlag("--rho0", "rho0", float, "prox, sh-prox: initial penalty rho, 1/pixel (default 1e-3)"),
    CliFlag("--eta", "eta", float, "prox, sh-prox: rho grows by this factor per iteration (default 1.01)"),
    CliFlag("--prox-iterations", "max_iterations", int,
            "prox, sh-prox: iterations of Algorithm 1 at most (default 3000; sh-prox: of its first cycle)"),
    CliFlag("--x-step", "x_step", str,
            "prox, sh-prox: x-step by pycolmap BA or numpy Gauss-Newton (defaults: prox pycolmap, sh-prox numpy)",
            choices=("pycolmap", "numpy")),
)
_P_IS_NORM = (("norm", "p"),)  # prox's per-observation norm is its p


# ---------------------------------------------------------------------------------------------------------------------
# the registrations (this order decides the help text of a shared flag)

register("l1", L1Options, "l1_slack:estimate_l1")
register("linf", LinfOptions, "linf:estimate_linf", pixel_units=True,
         cli_flags=_LINF + (CliFlag("--flag-above-sigma", "flag_above_sigma", bool, _FLAG_ABOVE),))
register("dk", DKOptions, "dalalyan_keriven:estimate_dk", pixel_units=True, cli_flags=_LINF)
register("irlp", IRLPOptions, "iteratively_reweighted:estimate_irlp", pixel_units=True, cli_flags=_IR)
register("irqp", IRQPOptions, "iteratively_reweighted:estimate_irqp", pixel_units=True, cli_flags=_IR)
register("sh", SHOptions, "sim_hartley:estimate_sh", pixel_units=True, cli_flags=_LINF + (
    CliFlag("--max-removed", "max_removed", int, "sh: stop once more than this many observations are removed"),
    CliFlag("--support-tol", "support_tol", float, _SUPPORT_TOL),
    CliFlag("--sh-support", "support", str, "sh: support set: slack (L1-LP violators, default) or residual",
            choices=("slack", "residual")),
))
register("kk", KKOptions, "ke_kanade:estimate_kk", pixel_units=True, cli_flags=(
    CliFlag("--num-outliers", "num_outliers", int, "kk: presumed number of outliers m"),
    CliFlag("--gap", "gap", float, "kk: bisection tolerance on the threshold, pixels"),
))
register("olsson", OlssonOptions, "olsson_eriksson_hartley:estimate_olsson")
register("prox", ProxOptions, "proximal_splitting:estimate_prox", needs_context=True, uses_solver=False,
         aliases=_P_IS_NORM,
         cli_flags=_PROX + (CliFlag("--flag-above-sigma", "mark_above_sigma", bool, _FLAG_ABOVE),))
register("sh-prox", ShProxOptions, "proximal_splitting:estimate_sh_prox", needs_context=True, uses_solver=False,
         aliases=_P_IS_NORM, cli_flags=_PROX + (
             CliFlag("--support-tol", "support_tol", float, _SUPPORT_TOL),
             CliFlag("--max-removed-fraction", "max_removed", float,
                     "sh-prox: stop before removing more than this fraction of the observations (default 0.5)"),
             CliFlag("--cycle-iterations", "cycle_iterations", int,
                     "sh-prox: iterations of Algorithm 1 per removal cycle after the first (default 400)"),
         ))
