"""The estimator contract: what an estimator receives, returns and may declare.

An estimator is a function registered under its ``--estimator`` name with
:func:`colmap_linf.estimators.register` (the declarations are in
:mod:`colmap_linf.estimators.options`). It is called through its
:class:`~colmap_linf.estimators.registry.EstimatorSpec`::

    spec = estimators.get("dk")
    result = spec.estimate(model, sigma, options, backend, solver_options, px_per_norm=px, context=ctx)

It receives

* ``model``, a :class:`~colmap_linf.problem.ResidualModel` in its own gauge
  (one frame fixed, depths ``c_p.theta + d_p >= min_depth``);
* ``sigma`` (N,), the inlier band of every observation in the model's
  normalized units;
* ``options``, an instance of the spec's ``options_type`` (a plain dataclass);
* ``backend``, a :class:`~colmap_linf.solvers.SolverBackend` (estimators ask
  it for its :class:`~colmap_linf.solvers.BackendCapabilities`, never for its
  name or type) and ``solver_options``, a
  :class:`~colmap_linf.solvers.SolverOptions`; both None for estimators that
  declare ``uses_solver=False``;
* ``px_per_norm`` (N,), the pixel scale of each observation (pixels per
  normalized unit), only if the spec declares ``pixel_units=True``: such an
  estimator works and reports in pixels and reads its pixel-valued options
  (``gap``, ``gamma``, ``support_tol``) in pixels; without the scale they are
  in the model's units;
* ``context``, an :class:`EstimateContext`, only if the spec declares
  ``needs_context=True`` (the caller builds it through the adapter; it needs
  the pycolmap model, so such estimators run in the caller's process).

It returns an :class:`EstimateResult`. Everything it declares besides the
function (options type, command-line flags, field aliases) lives in the
light module :mod:`colmap_linf.estimators.options`, so that the command line
can list names and flags without importing numpy.

This module imports nothing heavy: numpy appears in annotations only.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

if TYPE_CHECKING:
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

    Only estimators registered with ``needs_context=True`` get one (as the
    keyword ``context``); the LP estimators need nothing but the model.
    """

    initial_theta: np.ndarray | None = None  # (M,) the input model in the residual model's gauge
    norm_per_px: np.ndarray | None = None  # (N,) normalized units per pixel of each observation
    x_step: Callable | None = None  # x_step(target_px (N, 2), theta) -> theta: BA on moved measurements
    info: dict = field(default_factory=dict)
