"""The estimators; each registers itself under its ``--estimator`` name.

The registry is filled on first access to any name below (PEP 562), so that
importing a light submodule such as :mod:`.cli_options` (the command line's
flags, needed by ``colmap-linf --help``) does not import every estimator and
with them numpy and scipy.
"""

from __future__ import annotations

import importlib

_ESTIMATOR_MODULES = ("dk", "irlp", "kk", "l1", "linf", "olsson", "prox", "sh")
__all__ = ["ESTIMATORS", "OPTIONS", "EstimateContext", "EstimateResult", "register"]


def __getattr__(name):
    if name in __all__:
        for mod in _ESTIMATOR_MODULES:  # each registers "l1", "linf", "prox", ...
            importlib.import_module(f"{__name__}.{mod}")
        from . import base

        value = getattr(base, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
