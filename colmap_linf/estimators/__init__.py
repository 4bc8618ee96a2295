"""The estimators; each registers itself under its ``--estimator`` name."""

from . import dk, irlp, kk, l1, linf, olsson, prox, sh  # noqa: F401  (register "l1", "linf", "prox", ...)
from .base import ESTIMATORS, OPTIONS, EstimateContext, EstimateResult, register

__all__ = ["ESTIMATORS", "OPTIONS", "EstimateContext", "EstimateResult", "register"]
