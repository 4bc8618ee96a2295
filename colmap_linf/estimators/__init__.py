"""The estimators; each registers itself under its ``--estimator`` name."""

from . import dk, irlp, kk, l1, linf, olsson, sh  # noqa: F401  (register "l1", "linf", "dk", ...)
from .base import ESTIMATORS, OPTIONS, EstimateResult, register

__all__ = ["ESTIMATORS", "OPTIONS", "EstimateResult", "register"]
