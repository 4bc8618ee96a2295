"""The estimators; each registers itself under its ``--estimator`` name."""

from . import l1  # noqa: F401  (registers "l1")
from .base import ESTIMATORS, OPTIONS, EstimateResult, register

__all__ = ["ESTIMATORS", "OPTIONS", "EstimateResult", "register"]
