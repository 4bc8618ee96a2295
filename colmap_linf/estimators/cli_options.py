"""The command-line flags each estimator needs, for the CLI integrator.

``ESTIMATOR_FLAGS[name]`` lists ``(flag, field, type, help)``: the CLI adds
each ``flag`` once (a flag shared by several estimators appears under each of
them, with the same type) and passes a value given on the command line as
``CleanOptions.estimator_options[field]`` of the chosen estimator. A flag
the chosen estimator does not list is refused (:func:`estimator_options_from_flags`).
``CLEAN_FLAGS`` are fields of :class:`~colmap_linf.pipeline.options.CleanOptions`
itself that only some estimators use (refused by the library for the others).
"""

from __future__ import annotations

import click

from ..errors import InputError

_LINF = [
    ("--linf-method", "method", click.Choice(["bisection", "dinkelbach"]),
     "L-inf solver: bisection (paper, section 3; slack LPs on --solver fast) or dinkelbach (fewer programs, "
     "Clarabel)"),
    ("--gap", "gap", float, "L-inf stopping gap gamma_upper - gamma_lower, pixels (default 1e-3)"),
]
_IR = [
    ("--init", "init", click.Choice(["ones", "l1", "linf"]), "IR-LP/IR-QP start: ones (s0 = 1), l1 or linf"),
    ("--ir-gamma", "gamma", float, "IR-LP/IR-QP gamma of w = 1/(s + gamma), pixels (default 0.01)"),
    ("--ir-iterations", "max_iterations", int, "IR-LP/IR-QP iterations L (default 25)"),
]
_FLAG_ABOVE = "linf, prox: remove observations whose residual exceeds sigma (default: remove none)"
_SUPPORT_TOL = ("sh: the support set is taken at the level max - this, pixels (default 0.01); sh-prox: errors >= "
                "(1 - this) x max, a fraction (default 0.01)")
_PROX = [
    ("--rho0", "rho0", float, "prox, sh-prox: initial penalty rho, 1/pixel (default 1e-3)"),
    ("--eta", "eta", float, "prox, sh-prox: rho grows by this factor per iteration (default 1.01)"),
    ("--prox-iterations", "max_iterations", int,
     "prox, sh-prox: iterations of Algorithm 1 at most (default 3000; sh-prox: of its first cycle)"),
    ("--x-step", "x_step", click.Choice(["pycolmap", "numpy"]),
     "prox, sh-prox: x-step by pycolmap BA or numpy Gauss-Newton (defaults: prox pycolmap, sh-prox numpy)"),
]

ESTIMATOR_FLAGS: dict[str, list[tuple[str, str, type, str]]] = {
    "l1": [],
    "linf": _LINF + [("--flag-above-sigma", "flag_above_sigma", bool, _FLAG_ABOVE)],
    "dk": _LINF,
    "irlp": _IR,
    "irqp": _IR,
    "sh": _LINF + [
        ("--max-removed", "max_removed", int, "sh: stop once more than this many observations are removed"),
        ("--support-tol", "support_tol", float, _SUPPORT_TOL),
        ("--sh-support", "support", click.Choice(["slack", "residual"]),
         "sh: support set: slack (L1-LP violators, default) or residual"),
    ],
    "kk": [
        ("--num-outliers", "num_outliers", int, "kk: presumed number of outliers m"),
        ("--gap", "gap", float, "kk: bisection tolerance on the threshold, pixels"),
    ],
    "olsson": [],
    "prox": _PROX + [("--flag-above-sigma", "mark_above_sigma", bool, _FLAG_ABOVE)],
    "sh-prox": _PROX + [
        ("--support-tol", "support_tol", float, _SUPPORT_TOL),
        ("--max-removed-fraction", "max_removed", float,
         "sh-prox: stop before removing more than this fraction of the observations (default 0.5)"),
        ("--cycle-iterations", "cycle_iterations", int,
         "sh-prox: iterations of Algorithm 1 per removal cycle after the first (default 400)"),
    ],
}

CLEAN_FLAGS: list[tuple[str, str, type, str]] = [
    ("--outlier-factor", "outlier_factor", float, "outlier when slack/depth > factor x sigma"),
    ("--depth-weighted", "depth_weighted", bool, "second L1 pass weighted by 1/depth"),
    ("--norm", "norm", str, "per-observation residual norm: inf, 1 (LPs) or 2 (SOCPs, Clarabel)"),
]


def all_flags() -> dict[str, tuple[type, str]]:
    """``{flag: (type, help)}`` of every estimator flag, each once."""
    seen: dict[str, tuple[type, str]] = {}
    for flags in ESTIMATOR_FLAGS.values():
        for flag, _field, typ, help_text in flags:
            seen.setdefault(flag, (typ, help_text))
    return seen


def flag_dest(flag: str) -> str:
    """The click parameter name of an estimator flag: ``--num-outliers`` -> ``est_num_outliers``."""
    return "est_" + flag.lstrip("-").replace("-", "_")


def flag_users(flag: str) -> list[str]:
    """The estimators that use ``flag``."""
    return sorted(name for name, flags in ESTIMATOR_FLAGS.items() if any(f[0] == flag for f in flags))


def not_applicable(what: str, estimator: str, users: list[str]) -> InputError:
    """The one-line refusal of an option the chosen estimator does not use."""
    where = f"it is used by: {', '.join(users)}" if users else "no estimator uses it"
    return InputError(f"{what} does not apply to estimator {estimator!r} ({where})")


def estimator_options_from_flags(estimator: str, values: dict) -> dict:
    """``{field: value}`` for the chosen estimator from ``{flag: value or None}`` of every parsed flag.

    A flag given (not None) that ``estimator`` does not use raises :class:`InputError`.
    """
    fields = {flag: field for flag, field, _t, _h in ESTIMATOR_FLAGS.get(estimator, [])}
    out = {}
    for flag, value in values.items():
        if value is None:
            continue
        if flag not in fields:
            raise not_applicable(flag, estimator, flag_users(flag))
        out[fields[flag]] = value
    return out
