"""Problem formulation: the residual model A/C and the linear programs built on it."""

from .lp import LinearProgram, build_slack_lp
from .residuals import ResidualModel, VariableLayout, build_residual_model

__all__ = [
    "LinearProgram",
    "ResidualModel",
    "VariableLayout",
    "build_residual_model",
    "build_slack_lp",
]
