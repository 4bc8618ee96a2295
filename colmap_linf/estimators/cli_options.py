"""The command-line flags each estimator needs, for the CLI integrator.

``ESTIMATOR_FLAGS[name]`` lists ``(flag, field, type, help)``: the CLI adds
``flag`` once (options shared by several estimators appear under each of
them with the same field) and passes the given values as
``CleanOptions.estimator_options[field]`` when the chosen estimator's
options dataclass has that field (``OPTIONS[name].__dataclass_fields__``).
``CLEAN_FLAGS`` are fields of :class:`~colmap_linf.cleaning.CleanOptions`
itself. ``--norm`` is already a CleanOptions field ("inf", "1", now also "2").
"""

from __future__ import annotations

import click

_LINF = [
    ("--linf-method", "method", click.Choice(["bisection", "dinkelbach"]),
     "L-inf solver: bisection (paper, section 3; slack LPs on --solver fast) or dinkelbach (fewer programs, "
     "Clarabel)"),
    ("--gap", "gap", float, "L-inf stopping gap gamma_upper - gamma_lower, pixels (default 1e-3)"),
]

ESTIMATOR_FLAGS: dict[str, list[tuple[str, str, type, str]]] = {
    "l1": [],
    "linf": _LINF + [("--flag-above-sigma", "flag_above_sigma", bool,
                      "linf: remove observations whose residual exceeds sigma (default: remove none)")],
    "dk": _LINF,
    "irlp": [
        ("--init", "init", click.Choice(["ones", "l1", "linf"]), "IR-LP/IR-QP start: ones (s0 = 1), l1 or linf"),
        ("--ir-gamma", "gamma", float, "IR-LP/IR-QP gamma of w = 1/(s + gamma), pixels (default 0.01)"),
        ("--ir-iterations", "max_iterations", int, "IR-LP/IR-QP iterations L (default 25)"),
    ],
    "irqp": [
        ("--init", "init", click.Choice(["ones", "l1", "linf"]), "IR-LP/IR-QP start: ones (s0 = 1), l1 or linf"),
        ("--ir-gamma", "gamma", float, "IR-LP/IR-QP gamma of w = 1/(s + gamma), pixels (default 0.01)"),
        ("--ir-iterations", "max_iterations", int, "IR-LP/IR-QP iterations L (default 25)"),
    ],
    "sh": _LINF + [
        ("--max-removed", "max_removed", int, "sh: stop once more than this many observations are removed"),
        ("--support-tol", "support_tol", float, "sh: the support set is taken at the level max - this, pixels"),
        ("--sh-support", "support", click.Choice(["slack", "residual"]),
         "sh: support set: slack (L1-LP violators, default) or residual"),
    ],
    "kk": [
        ("--num-outliers", "num_outliers", int, "kk: presumed number of outliers m"),
        ("--gap", "gap", float, "kk: bisection tolerance on the threshold, pixels"),
    ],
    "olsson": [],
}

CLEAN_FLAGS: list[tuple[str, str, type, str]] = [
    ("--fix-cameras", "fix_cameras", bool, "triangulation only: keep every pose, re-estimate and clean points"),
    ("--norm", "norm", str, "per-observation residual norm: inf, 1 (LPs) or 2 (SOCPs, Clarabel)"),
]


def estimator_options_from_flags(estimator: str, values: dict) -> dict:
    """``{field: value}`` for the chosen estimator from ``{field: value or None}`` of every parsed flag."""
    from . import OPTIONS

    fields = OPTIONS[estimator].__dataclass_fields__
    return {k: v for k, v in values.items() if v is not None and k in fields}
