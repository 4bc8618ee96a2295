"""Convex programs on the quasi-convex residual model, for every residual norm.

All programs here constrain, for every observation ``p``::

    || A_p theta + b_p ||_norm  <=  gamma_p (c_p.theta + d_p) + (E z)_p,     c_p.theta + d_p >= min_depth

with extra variables ``z`` (slacks, or the level ``t`` of a feasibility
problem) entering through the sparse (N, k) matrix ``E``. For ``norm`` "inf"
and "1" this is an LP (four rows per observation, from
:func:`~colmap_linf.problem.lp._residual_rows`); for ``norm`` "2" each
observation gives one 3-dimensional second-order cone and the program is an
SOCP (:class:`~colmap_linf.problem.cone.ConeProgram`). Variables:
``x = [theta, z]``.

The builders:

* :func:`build_slack_program`: the L1-slack problem (9) of Dalalyan & Keriven [1]_
  in any norm, optionally with a quadratic objective (IR-QP);
* :func:`build_level_program`: the feasibility problem ``P_{s,gamma}`` of
  section 3 written as ``min t`` (``t <= 0`` iff feasible), also used
  with weights for the Dinkelbach-type step;
* :func:`build_dinkelbach_lp`: that step (norms inf and 1) as an LP with the
  slack LP's block structure, ``t`` a border column, for the ``fast`` solver.

Helpers: :func:`scale_residuals` (units: pixels instead of normalized
coordinates), :func:`restrict` (the model on a subset of observations),
:func:`residual_norms` (r_p at theta).

References
----------
.. [1] A. Dalalyan and R. Keriven, "Robust estimation for an inverse problem arising in multiview
   geometry", Journal of Mathematical Imaging and Vision 43(1), 10-23, 2012.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import scipy.sparse as sp

from .cone import ConeProgram
from .lp import LinearProgram, _residual_rhs, _residual_rows, _slack_columns, slack_blocks_info
from .residuals import ResidualModel, VariableLayout

NORMS = ("inf", "1", "2")


def check_norm(norm: str) -> str:
    norm = str(norm)
    if norm not in NORMS:
        raise ValueError(f"norm {norm!r} is not one of {', '.join(NORMS)}")
    return norm


def residual_norms(model: ResidualModel, theta: np.ndarray, norm: str = "inf") -> np.ndarray:
    """(N,) ||r_p||_norm at ``theta`` (inf where the depth is not positive)."""
    num = model.numerators(theta)
    size = {"inf": lambda a: np.abs(a).max(axis=1), "1": lambda a: np.abs(a).sum(axis=1),
            "2": lambda a: np.linalg.norm(a, axis=1)}[check_norm(norm)](num)
    depth = model.depths(theta)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(depth > 0, size / np.where(depth > 0, depth, 1.0), np.inf)


def numerator_norms(model: ResidualModel, theta: np.ndarray, norm: str = "inf") -> np.ndarray:
    num = model.numerators(theta)
    return {"inf": lambda a: np.abs(a).max(axis=1), "1": lambda a: np.abs(a).sum(axis=1),
            "2": lambda a: np.linalg.norm(a, axis=1)}[check_norm(norm)](num)


def scale_residuals(model: ResidualModel, scale: np.ndarray) -> ResidualModel:
    """The same model with residual p multiplied by ``scale[p]`` (e.g. pixels per normalized unit).

    Keeps the structure hints ``obs_point`` / ``obs_frame`` (the ``fast`` solver needs them).
    """
    s2 = np.repeat(np.asarray(scale, float), 2)
    return replace(model, A=sp.diags(s2) @ model.A, b=model.b * s2)


def restrict(model: ResidualModel, obs_mask: np.ndarray) -> tuple[ResidualModel, np.ndarray]:
    """The model on the observations in ``obs_mask``, with only the variables they touch.

    Returns ``(sub, columns)``: ``theta_sub = theta[columns]`` (so for the input placement, ``theta_input``,
    when the model has one). With the
    structure hints (``obs_point`` / ``obs_frame``, as built by
    :func:`~colmap_linf.problem.build_residual_model`) the columns are whole
    3-blocks (the free frames, then the points, then the rig scale column if
    used) of the observations' frames and points, and ``sub`` carries its own
    layout and renumbered hints, so its slack LP is the ``fast`` solver's
    (``lp.info['blocks']``). Without them: the columns any row touches, and
    ``sub.layout`` is the parent's (it does not describe ``theta_sub``).
    """
    obs = np.nonzero(obs_mask)[0]
    rows2 = np.stack([2 * obs, 2 * obs + 1], axis=1).ravel()
    A = model.A[rows2]
    C = model.C[obs]
    if model.obs_point is None or model.obs_frame is None:
        used = np.zeros(model.num_variables, bool)
        used[A.indices] = True
        used[C.indices] = True
        cols = np.nonzero(used)[0]
        return ResidualModel(A[:, cols].tocsr(), model.b[rows2], C[:, cols].tocsr(), model.d[obs], model.layout,
                             model.fixed_translations, theta_input=_columns_of(model.theta_input, cols)), cols
    lay = model.layout
    points, obs_point = np.unique(model.obs_point[obs], return_inverse=True)
    frames, obs_frame = np.unique(model.obs_frame[obs], return_inverse=True)
    fcol = lay.frame_column[frames]
    free = fcol >= 0
    frame_column = np.full(len(frames), -1, dtype=np.int64)
    frame_column[free] = 3 * np.arange(int(free.sum()))
    point_column = 3 * int(free.sum()) + 3 * np.arange(len(points), dtype=np.int64)
    three = np.arange(3)
    cols = np.concatenate([(fcol[free][:, None] + three).ravel(), (lay.point_column[points][:, None] + three).ravel()])
    scale_column = -1
    if lay.scale_column >= 0 and (A[:, [lay.scale_column]].nnz or C[:, [lay.scale_column]].nnz):
        scale_column = len(cols)
        cols = np.append(cols, lay.scale_column)
    layout = VariableLayout(frame_column, point_column, len(cols), scale_column)
    return ResidualModel(A[:, cols].tocsr(), model.b[rows2], C[:, cols].tocsr(), model.d[obs], layout,
                         model.fixed_translations[frames], obs_point.astype(np.int64),
                         obs_frame.astype(np.int64), _columns_of(model.theta_input, cols)), cols


def _columns_of(theta: np.ndarray | None, cols: np.ndarray) -> np.ndarray | None:
    return None if theta is None else np.asarray(theta, float)[cols]


def _depth_rows(model: ResidualModel, min_depth: float):
    """-C theta <= d - min_depth for the observations whose depth depends on theta."""
    has = np.diff(model.C.indptr) > 0
    if np.any(~has & (model.d < min_depth)):
        raise ValueError("an observation has a constant depth below min_depth")
    return -model.C[has], model.d[has] - min_depth


def _program(model: ResidualModel, gamma, norm: str, E: sp.spmatrix, c_extra, lb_extra, ub_extra,
             min_depth: float, extra_rows=None, P_extra=None, c_theta=None):
    """Assemble the program; see the module docstring. Returns LinearProgram or ConeProgram."""
    norm = check_norm(norm)
    N, M = model.num_observations, model.num_variables
    gamma = np.broadcast_to(np.asarray(gamma, float), (N,))
    E = sp.csr_matrix(E)
    k = E.shape[1]
    D, hD = _depth_rows(model, min_depth)
    lin_blocks = [sp.hstack([D, sp.csr_matrix((D.shape[0], k))])]
    lin_rhs = [hD]
    soc_A = soc_b = None
    if norm in ("inf", "1"):
        G, h = _residual_rows(model, gamma, norm)  # G theta - s_p <= h
        Erep = E[np.repeat(np.arange(N), 4)]
        lin_blocks.insert(0, sp.hstack([G, -Erep]))
        lin_rhs.insert(0, h)
    else:
        # s = soc_b - soc_A x in SOC(3):  (gamma (c theta + d) + E z,  a1 theta + b1,  a2 theta + b2)
        A0 = sp.hstack([-(sp.diags(gamma) @ model.C), -E])
        A1 = sp.hstack([-model.A[0::2], sp.csr_matrix((N, k))])
        A2 = sp.hstack([-model.A[1::2], sp.csr_matrix((N, k))])
        perm = np.arange(3 * N).reshape(3, N).T.ravel()
        soc_A = sp.vstack([A0, A1, A2], format="csr")[perm]
        soc_b = np.stack([gamma * model.d, model.b[0::2], model.b[1::2]], axis=1).ravel()
    if extra_rows is not None:
        rows, rhs = extra_rows
        lin_blocks.append(sp.csr_matrix(rows))
        lin_rhs.append(np.asarray(rhs, float))
    A_ub = sp.vstack(lin_blocks, format="csr")
    b_ub = np.concatenate(lin_rhs)
    c = np.concatenate([np.zeros(M) if c_theta is None else c_theta, np.asarray(c_extra, float)])
    lb = np.concatenate([np.full(M, -np.inf), np.broadcast_to(lb_extra, (k,))])
    ub = np.concatenate([np.full(M, np.inf), np.broadcast_to(ub_extra, (k,))])
    info = {"theta": slice(0, M), "extra": slice(M, M + k)}
    if soc_A is None and P_extra is None:
        return LinearProgram(c, A_ub, b_ub, lb, ub, info=info)
    P = None
    if P_extra is not None:
        P = sp.block_diag([sp.csc_matrix((M, M)), sp.csc_matrix(P_extra)], format="csc")
    return ConeProgram(c, A_ub, b_ub, lb, ub, soc_A, soc_b, P, info=info)


def build_slack_program(model: ResidualModel, sigma, weights=None, norm: str = "inf", min_depth: float = 1.0,
                        quadratic: bool = False):
    """L1-slack problem (9) in any norm: ``min sum w_p s_p`` (or ``sum w_p s_p^2`` if quadratic).

    ``||A_p theta + b_p|| <= sigma_p (c_p.theta + d_p) + s_p``, depth >= min_depth, s >= 0.
    Variables ``[theta, s]``; ``info['slack']`` is the slice of s.
    """
    N = model.num_observations
    w = np.ones(N) if weights is None else np.asarray(weights, float)
    E = sp.identity(N, format="csr")
    if quadratic:
        prog = _program(model, sigma, norm, E, np.zeros(N), 0.0, np.inf, min_depth, P_extra=sp.diags(2.0 * w))
    else:
        prog = _program(model, sigma, norm, E, w, 0.0, np.inf, min_depth)
    prog.info["slack"] = prog.info["extra"]
    return prog


def build_level_program(model: ResidualModel, gamma: float, norm: str = "inf", min_depth: float = 1.0,
                        t_weights=None, t_lower: float = -np.inf, depth_budget: float | None = None,
                        reference_depths=None):
    """``min t  s.t.  ||A_p theta + b_p|| - gamma (c_p.theta + d_p) <= t w_p``, depth >= min_depth.

    With ``w = 1`` this is the feasibility problem P_{s,gamma} of Dalalyan &
    Keriven, section 3: feasible iff the optimal t <= 0. With ``w_p`` = the
    depths at the current estimate it is the Dinkelbach-type step of
    Crouzeix-Ferland-Schaible / Gugat; ``depth_budget`` then bounds
    ``sum_p depth_p / reference_depth_p <= depth_budget`` so that the step
    stays bounded. Variables ``[theta, t]``; ``info['t']`` is the index of t.
    """
    N = model.num_observations
    w = np.ones(N) if t_weights is None else np.asarray(t_weights, float)
    E = sp.csr_matrix(w.reshape(-1, 1))
    extra = None
    if depth_budget is not None:
        row, rhs = _depth_budget_row(model, depth_budget, reference_depths)
        extra = (sp.hstack([row, sp.csr_matrix((1, 1))]), rhs)
    prog = _program(model, gamma, norm, E, np.ones(1), t_lower, np.inf, min_depth, extra_rows=extra)
    prog.info["t"] = model.num_variables
    return prog


def _depth_budget_row(model: ResidualModel, depth_budget: float, reference_depths):
    """(the row over theta (1, M), its right-hand side (1,)) of ``sum_p depth_p / reference_depth_p <= budget``."""
    inv = 1.0 / np.asarray(reference_depths, float)
    return sp.csr_matrix(inv @ model.C), np.array([depth_budget - float(inv @ model.d)])


DINKELBACH_PENALTY = 2.0  # build_dinkelbach_lp: slack cost W_p = this / w_p, above every dual multiplier (exact)


def build_dinkelbach_lp(model: ResidualModel, sigma, t_weights, min_depth: float = 1.0, norm: str = "inf",
                        depth_budget: float | None = None, reference_depths=None) -> LinearProgram:
    """The Dinkelbach-type step of :func:`build_level_program` as an LP the ``fast`` solver exploits.

    ``min t + sum_p W_p s_p  s.t.  ||A_p theta + b_p|| - sigma_p (c_p.theta + d_p) <= t w_p + s_p``,
    ``c_p.theta + d_p >= min_depth``, ``s >= 0``, and with ``depth_budget`` the one dense row
    ``sum_p depth_p / reference_depth_p <= depth_budget``. Norms "inf" and "1" (four rows per observation).

    The slacks make it the slack LP's block structure (observation p: its four residual rows, its depth row,
    its slack, its point and frame), with ``t`` one more column in every residual row: the border the ``fast``
    solver eliminates last, as a rig model's scale column (docs/fast_solver.md, "Rig border column"). They
    change nothing at the optimum: the level program's dual has ``sum_p w_p Y_p = 1`` (the column of ``t``),
    ``Y_p >= 0`` the multipliers of p's rows, so ``Y_p <= 1 / w_p < W_p = DINKELBACH_PENALTY / w_p``, and by
    the exact penalty theorem every optimum has ``s = 0``: the level program's optimum and solutions.

    Variables ``[theta, t, s]``: ``info['model_theta']`` is theta's slice, ``info['t']`` the index of t;
    ``info['theta']`` and ``info['slack']`` are the columns before the slacks and the slacks, as the ``fast``
    solver reads them. Needs the structure hints and no rig scale column (that would be a second border).
    """
    if model.obs_point is None or model.obs_frame is None or model.layout.scale_column >= 0:
        raise ValueError("the Dinkelbach LP needs the structure hints and a model without a rig scale column")
    norm = check_norm(norm)
    if norm == "2":
        raise ValueError("the Dinkelbach LP is an LP: norm 'inf' or '1'")
    N, M = model.num_observations, model.num_variables
    sigma = np.broadcast_to(np.asarray(sigma, float), (N,))
    w = np.broadcast_to(np.asarray(t_weights, float), (N,))
    if not np.all(w > 0) or not np.all(np.isfinite(w)):
        raise ValueError("the t weights must be positive and finite")
    G = _residual_rows(model, sigma, norm)[0]
    tcol = sp.csr_matrix((-np.repeat(w, 4), (np.arange(4 * N), np.zeros(4 * N, np.int64))), shape=(4 * N, 1))
    blocks = [sp.hstack([G, tcol, _slack_columns(N)]), sp.hstack([-model.C, sp.csr_matrix((N, 1 + N))])]
    rhs = [_residual_rhs(model, sigma, norm), model.d - min_depth]
    if depth_budget is not None:
        row, budget_rhs = _depth_budget_row(model, depth_budget, reference_depths)
        blocks.append(sp.hstack([row, sp.csr_matrix((1, 1 + N))]))
        rhs.append(budget_rhs)
    c = np.concatenate([np.zeros(M), [1.0], DINKELBACH_PENALTY / w])
    lb = np.concatenate([np.full(M + 1, -np.inf), np.zeros(N)])
    info = {"theta": slice(0, M + 1), "slack": slice(M + 1, M + 1 + N), "model_theta": slice(0, M), "t": M,
            "blocks": {**slack_blocks_info(model), "scale_column": M, "dense_rows": int(depth_budget is not None)}}
    return LinearProgram(c, sp.vstack(blocks, format="csr"), np.concatenate(rhs), lb, np.full(M + 1 + N, np.inf),
                         info=info)
