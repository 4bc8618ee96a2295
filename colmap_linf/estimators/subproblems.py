"""Solves on a subset of the observations, and estimation in independent chunks.

The pieces shared by the estimators built on the L1-slack and L-inf programs
(``dk``, ``sh``, ``kk``, ``olsson``, ``irlp``) and by the caller's
fixed-camera path (:func:`estimate_in_chunks`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..problem import ResidualModel
from ..problem.feasibility import residual_norms, restrict
from ..solvers import SolverResult
from .base import EstimateResult
from .l1_slack import solve_slack_lp
from .linf import LinfSolution, linf_units, minimize_max_residual


@dataclass(frozen=True)
class SubsetLinf:
    """What :func:`linf_on_subset` returns."""

    theta: np.ndarray  # (M,) the full variable vector: the subset's variables solved, the others as given
    solution: LinfSolution  # the L-inf solve, in reporting units
    residuals: np.ndarray  # (K,) residuals of the active observations at the estimate, reporting units
    indices: np.ndarray  # (K,) indices of the active observations


@dataclass(frozen=True)
class SubsetSlack:
    """What :func:`slack_on_subset` returns."""

    theta: np.ndarray  # (M,) the full variable vector: the subset's variables solved, the others as given
    slack: np.ndarray  # (K,) minimal slacks of the active observations
    depths: np.ndarray  # (K,) their depths
    result: SolverResult  # the solver's report
    indices: np.ndarray  # (K,) indices of the active observations


def unit_scale(px_per_norm, n: int) -> np.ndarray:
    """(N,) model units per reporting unit: 1/px_per_norm with a pixel hint, else ones."""
    return np.ones(n) if px_per_norm is None else 1.0 / np.asarray(px_per_norm, float)


def linf_on_subset(model: ResidualModel, active: np.ndarray, theta: np.ndarray, px_per_norm, norm: str,
                   method: str, gap: float, min_depth: float, backend, solver_options, max_iterations: int = 100,
                   warm: bool = True) -> SubsetLinf:
    """L-inf on the observations in ``active``; the variables they do not touch keep ``theta``'s values."""
    idx = np.nonzero(active)[0]
    sub, cols = restrict(model, active)
    scaled, _ = linf_units(sub, None if px_per_norm is None else np.asarray(px_per_norm)[idx])
    theta0 = theta[cols] if warm else None
    if theta0 is not None and np.any(sub.depths(theta0) < min_depth * (1 - 1e-9)):
        theta0 = None
    sol = minimize_max_residual(scaled, norm, method, gap, min_depth, backend, solver_options, theta0=theta0,
                                max_iterations=max_iterations)
    out = np.array(theta, float, copy=True)
    out[cols] = sol.theta
    return SubsetLinf(out, sol, residual_norms(scaled, sol.theta, norm), idx)


def slack_on_subset(model: ResidualModel, active: np.ndarray, theta: np.ndarray, sigma: np.ndarray, weights,
                    norm: str, min_depth: float, backend, solver_options, quadratic: bool = False) -> SubsetSlack:
    """The L1-slack program on the observations in ``active``; the variables they do not touch keep ``theta``'s."""
    idx = np.nonzero(active)[0]
    sub, cols = restrict(model, active)
    w = None if weights is None else np.asarray(weights)[idx]
    sol = solve_slack_lp(sub, sigma[idx], w, norm, min_depth, backend, solver_options, quadratic=quadratic)
    out = np.array(theta, float, copy=True)
    out[cols] = sol.theta
    return SubsetSlack(out, sol.slack, sol.depths, sol.result, idx)


def positive_residual(r: np.ndarray, sigma: np.ndarray, tol: float) -> np.ndarray:
    """Observations with positive slack: residual above sigma (relative tolerance ``tol``)."""
    return r > sigma * (1.0 + tol)


def estimate_in_chunks(estimate, model: ResidualModel, obs_point: np.ndarray, sigma: np.ndarray, options, backend,
                       solver_options, px_per_norm=None, points_per_chunk: int = 50, threads: int = 2):
    """Run ``estimate`` on groups of points separately: for models whose points decouple (all poses fixed).

    ``estimate`` is an :meth:`EstimatorSpec.estimate <colmap_linf.estimators.registry.EstimatorSpec.estimate>`
    (or a function with its signature). The chunks run on ``threads`` threads when the backend declares
    ``capabilities.threads``, else one after the other. Measured (fix_cameras, 20 frames, 3000 points,
    60k observations, Clarabel, L1 LP): one batched LP 31 s; chunks of ~50 points 13 s sequential, 10 s on
    2 threads.
    """
    from concurrent.futures import ThreadPoolExecutor

    points = np.unique(obs_point)
    chunks = np.array_split(points, max(1, int(np.ceil(len(points) / points_per_chunk))))
    px = None if px_per_norm is None else np.asarray(px_per_norm)

    def one(chunk):
        mask = np.isin(obs_point, chunk)
        sub, cols = restrict(model, mask)
        kw = {} if px is None else {"px_per_norm": px[mask]}
        return _Chunk(mask, cols, estimate(sub, sigma[mask], options, backend, solver_options, **kw))

    workers = threads if backend.capabilities.threads and len(chunks) > 1 else 1
    if workers > 1:
        with ThreadPoolExecutor(workers) as pool:
            parts = list(pool.map(one, chunks))
    else:
        parts = [one(c) for c in chunks]
    return _merge_chunks(model, parts)


@dataclass(frozen=True)
class _Chunk:
    mask: np.ndarray  # (N,) bool, the chunk's observations
    cols: np.ndarray  # its variables
    result: EstimateResult


def _merge_chunks(model: ResidualModel, parts: list[_Chunk]) -> EstimateResult:
    """One EstimateResult from the chunks': worst case over chunks for bounds (``gamma*``), sums for counts."""
    theta = np.zeros(model.num_variables)
    outliers = np.zeros(model.num_observations, bool)
    solves, info = [], {"chunks": len(parts)}
    for part in parts:
        res = part.result
        theta[part.cols] = res.theta
        outliers[part.mask] = res.outliers
        solves += res.solves
        for k, v in res.info.items():
            if isinstance(v, (bool, str)) or not np.isscalar(v):
                info.setdefault(k, v)
            elif k.startswith("gamma"):
                info[k] = max(info.get(k, -np.inf), float(v))
            else:
                info[k] = info.get(k, 0) + v
    return EstimateResult(theta=theta, outliers=outliers, depths=model.depths(theta), slack=None,
                          objective=float(sum(p.result.objective for p in parts)), solves=solves, info=info)
