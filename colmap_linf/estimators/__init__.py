"""The estimators; each registers itself under its ``--estimator`` name."""

from . import (
    l1,  # noqa: F401  (registers "l1")
    prox,  # noqa: F401  (registers "prox", "sh-prox")
)
from .base import ESTIMATORS, OPTIONS, EstimateContext, EstimateResult, register

__all__ = ["ESTIMATORS", "OPTIONS", "EstimateContext", "EstimateResult", "register"]
