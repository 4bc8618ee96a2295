"""The estimators behind ``--estimator``, each declared once in :mod:`.options`.

The contract (what an estimator receives, returns and may declare) is in
:mod:`.base`; the registry in :mod:`.registry`. Importing this package is
light (no numpy or scipy): an estimator's module is imported on the first
call of its :meth:`EstimatorSpec.estimate`.

Call an estimator through its spec::

    from colmap_linf import estimators

    spec = estimators.get("dk")
    result = spec.estimate(model, sigma, spec.options_type(), backend, solver_options,
                           px_per_norm=px, context=context)  # each passed on only if the spec declares it

``names()`` lists the estimators, ``cli_flags()`` every flag once,
``options_from_flags`` / ``make_options`` build the options (refusing what
the chosen estimator does not use, :func:`not_applicable`).

The modules, named after what they implement (the registry names in brackets):
:mod:`.l1_slack` (``l1``), :mod:`.linf` (``linf``), :mod:`.dalalyan_keriven`
(``dk``), :mod:`.iteratively_reweighted` (``irlp``, ``irqp``),
:mod:`.sim_hartley` (``sh``), :mod:`.ke_kanade` (``kk``),
:mod:`.olsson_eriksson_hartley` (``olsson``), :mod:`.proximal_splitting`
(``prox``, ``sh-prox``); :mod:`.subproblems` holds the solves on a subset of
the observations that several of them share.
"""

from __future__ import annotations

from . import options as _options  # noqa: F401  (registers every estimator)
from .base import EstimateContext, EstimateResult
from .registry import (
    SHARED_FLAGS,
    CliFlag,
    EstimatorSpec,
    cli_flags,
    flag_users,
    get,
    make_options,
    names,
    not_applicable,
    options_from_flags,
    register,
    specs,
)

__all__ = [
    "SHARED_FLAGS",
    "CliFlag",
    "EstimateContext",
    "EstimateResult",
    "EstimatorSpec",
    "cli_flags",
    "flag_users",
    "get",
    "make_options",
    "names",
    "not_applicable",
    "options_from_flags",
    "register",
    "specs",
]
