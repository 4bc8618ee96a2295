"""What every estimator returns, and the registry behind ``--estimator``."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np


@dataclass
class EstimateResult:
    """The estimate of one (sub)problem, in the estimator's own gauge."""

    theta: np.ndarray  # (M,) free translations then points
    outliers: np.ndarray  # (N,) bool, observations the estimator rejects
    depths: np.ndarray  # (N,) c_p.theta + d_p at the estimate
    slack: np.ndarray | None = None  # (N,) L1 slack s_p, when the estimator has one
    objective: float = float("nan")
    solves: list = field(default_factory=list)  # SolverResult of every LP/QP solved
    info: dict = field(default_factory=dict)  # estimator-specific figures (cycles, bracket, ...)


@dataclass
class EstimateContext:
    """What an estimator may need beyond the residual model, built by the caller through the adapter.

    Only estimators whose function has ``uses_context = True`` get one (as the
    keyword ``context``); the LP estimators need nothing but the model.
    """

    initial_theta: np.ndarray | None = None  # (M,) the input model in the residual model's gauge
    norm_per_px: np.ndarray | None = None  # (N,) normalized units per pixel of each observation
    x_step: Callable | None = None  # x_step(target_px (N, 2), theta) -> theta: BA on moved measurements
    info: dict = field(default_factory=dict)


# name -> function(model, sigma, options, backend, solver_options, px_per_norm=None) -> EstimateResult
# ``sigma`` (N,) is in normalized units; ``px_per_norm`` (N,), optional, is the pixel scale of each
# observation (pixels per normalized unit): estimators that report errors (linf, dk, sh, kk) use it to
# work and report in pixels, and read their pixel-valued options (gap, gamma, support_tol) in pixels.
ESTIMATORS: dict[str, Callable] = {}
OPTIONS: dict[str, type] = {}


def register(name: str, options_type: type):
    def deco(fn):
        ESTIMATORS[name] = fn
        OPTIONS[name] = options_type
        return fn

    return deco
