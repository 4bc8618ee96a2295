"""Linear programs on the residual model, as plain records.

A :class:`LinearProgram` is ``min c.x  s.t.  A_ub x <= b_ub,  lb <= x <= ub``
with scipy sparse ``A_ub``; it knows nothing of any solver backend.
:func:`build_slack_lp` builds problem (9) of Dalalyan & Keriven [1]_.

References
----------
.. [1] A. Dalalyan and R. Keriven, "Robust estimation for an inverse problem arising in multiview
   geometry", Journal of Mathematical Imaging and Vision 43(1), 10-23, 2012.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .residuals import ResidualModel


class LinearProgram:
    """min c.x subject to A_ub x <= b_ub and lb <= x <= ub (bounds may be +-inf).

    ``A_ub`` may be given as a function returning the matrix: it is then built on first use. A slack LP of
    :func:`build_slack_lp` does that and carries ``slack_blocks`` (:class:`SlackBlocks`, the same rows per
    observation), which the ``fast`` solver reads instead: on that path the sparse matrix is never built.
    """

    def __init__(self, c: np.ndarray, A_ub, b_ub: np.ndarray, lb: np.ndarray, ub: np.ndarray,
                 info: dict | None = None, slack_blocks: SlackBlocks | None = None):
        self.c, self.b_ub, self.lb, self.ub = c, b_ub, lb, ub
        self.info = {} if info is None else info  # named variable slices etc., for callers
        self.slack_blocks = slack_blocks
        self._A_ub = A_ub

    @property
    def A_ub(self) -> sp.csr_matrix:
        if callable(self._A_ub):
            self._A_ub = self._A_ub()
        return self._A_ub

    @property
    def num_variables(self) -> int:
        return len(self.c)

    @property
    def num_constraints(self) -> int:
        return len(self.b_ub)

    def violation(self, x: np.ndarray) -> float:
        """Largest violation of any constraint or bound by ``x``."""
        rows = self.A_ub @ x - self.b_ub
        worst = max(float(rows.max(initial=0.0)), 0.0)
        worst = max(worst, float(np.max(self.lb - x, initial=0.0)), float(np.max(x - self.ub, initial=0.0)))
        return worst


@dataclass(frozen=True, eq=False)
class SlackBlocks:
    """The rows of a slack LP per observation, on its 6 slots (its point's x, y, z, then its frame's).

    Observation p owns the 4 residual rows ``4p..4p+3`` (slack coefficient -1 each) and the depth row
    ``4N + p`` of :func:`build_slack_lp`; :meth:`block` computes them from the residual model's rows with the
    arithmetic of :func:`_residual_rows` (the same values as the sparse matrix's entries).
    """

    rows: np.ndarray  # (N, 3, 6): a_p1, a_p2, c_p (ResidualModel.observation_rows)
    sigma: np.ndarray  # (N,) the band of each observation
    norm: str  # "inf" or "1"
    # a dict shared by a sequence of slack LPs on one residual model (SlackLevels' levels), where a solver keeps
    # what it derives from the observations' points and frames alone (fast's internal order, pairs and chunks)
    # and so computes once per sequence; None: nothing is kept
    layout_cache: dict | None = None

    def block(self, lo: int, hi: int, out: np.ndarray | None = None) -> np.ndarray:
        """(hi - lo, 5, 6): the 4 residual rows and the depth row of observations lo..hi-1 (into ``out``)."""
        r = self.rows[lo:hi]
        a1, a2, c = r[:, 0], r[:, 1], r[:, 2]
        sc = self.sigma[lo:hi, None] * c
        out = np.empty((hi - lo, 5, 6)) if out is None else out
        if self.norm == "inf":
            out[:, 0], out[:, 1], out[:, 2], out[:, 3] = a1 - sc, -a1 - sc, a2 - sc, -a2 - sc
        else:
            out[:, 0], out[:, 1], out[:, 2], out[:, 3] = a1 + a2 - sc, a1 - a2 - sc, -a1 + a2 - sc, -a1 - a2 - sc
        out[:, 4] = -c
        return np.add(out, 0.0, out=out)  # -0.0 -> 0.0, as the sparse entries read into zeroed blocks


def _residual_rows(model: ResidualModel, sigma: np.ndarray, norm: str):
    """Rows (G_theta, h) with  G_theta theta - s_p <= h  meaning ``||r_p||_norm <= sigma_p + s_p/depth``.

    For the L-inf norm each coordinate gets its own pair of rows; for the L1
    norm the four sign patterns of (r_x, r_y) do. Either way, four rows per
    observation, ordered observation-major.
    """
    N = model.num_observations
    A = model.A
    a1, a2 = A[0::2], A[1::2]
    sC = sp.diags(sigma) @ model.C
    if norm == "inf":
        blocks = [a1 - sC, -a1 - sC, a2 - sC, -a2 - sC]
    else:
        blocks = [a1 + a2 - sC, a1 - a2 - sC, -a1 + a2 - sC, -a1 - a2 - sC]
    # interleave the four blocks so that rows 4p..4p+3 belong to observation p
    G = sp.vstack(blocks, format="csr")
    perm = np.arange(4 * N).reshape(4, N).T.ravel()
    return G[perm], _residual_rhs(model, sigma, norm)


def _residual_rhs(model: ResidualModel, sigma: np.ndarray, norm: str) -> np.ndarray:
    """h of :func:`_residual_rows` (4 per observation, observation-major)."""
    b1, b2 = model.b[0::2], model.b[1::2]
    sd = sigma * model.d
    if norm == "inf":
        hs = [-b1 + sd, b1 + sd, -b2 + sd, b2 + sd]
    elif norm == "1":
        hs = [-(b1 + b2) + sd, -(b1 - b2) + sd, (b1 - b2) + sd, (b1 + b2) + sd]
    else:
        raise ValueError(f"norm {norm!r} is not linear (use 'inf' or '1')")
    return np.stack(hs, axis=1).ravel()


def _slack_columns(N: int) -> sp.csr_matrix:
    """(4N, N): observation p's slack, coefficient -1 in its four residual rows 4p..4p+3."""
    return sp.csr_matrix((-np.ones(4 * N), (np.arange(4 * N), np.repeat(np.arange(N), 4))), shape=(4 * N, N))


def slack_blocks_info(model: ResidualModel) -> dict:
    """``lp.info['blocks']`` of a slack-structured LP on ``model``: each observation's point and frame columns
    (-1: a fixed frame), the number of frame columns, 4 residual rows per observation."""
    return {"obs_point_col": model.layout.point_column[model.obs_point],
            "obs_frame_col": model.layout.frame_column[model.obs_frame],
            "num_frame_columns": int(3 * len(model.layout.free_frames)), "rows_per_obs": 4}


def build_slack_lp(model: ResidualModel, sigma: np.ndarray, weights: np.ndarray | None = None,
                   norm: str = "inf", min_depth: float = 1.0, layout_cache: dict | None = None) -> LinearProgram:
    """The L1-slack LP of Dalalyan & Keriven, problem (9), one slack per observation.

    ``min sum_p w_p s_p  s.t.  |a_pl.theta + b_pl| <= sigma_p (c_p.theta + d_p) + s_p``,
    ``c_p.theta + d_p >= min_depth``, ``s_p >= 0``. Variables: ``x = [theta, s]``.
    ``sigma`` is per observation in normalized units. ``layout_cache``: one dict passed to every LP of a
    sequence on ``model`` (:attr:`SlackBlocks.layout_cache`).
    """
    N, M = model.num_observations, model.num_variables
    sigma = np.broadcast_to(np.asarray(sigma, float), (N,))
    w = np.ones(N) if weights is None else np.asarray(weights, float)
    h = _residual_rhs(model, sigma, norm)

    def matrix() -> sp.csr_matrix:
        G = _residual_rows(model, sigma, norm)[0]
        depth = sp.hstack([-model.C, sp.csr_matrix((N, N))])
        return sp.vstack([sp.hstack([G, _slack_columns(N)]), depth], format="csr")

    b_ub = np.concatenate([h, model.d - min_depth])
    c = np.concatenate([np.zeros(M), w])
    lb = np.concatenate([np.full(M, -np.inf), np.zeros(N)])
    ub = np.full(M + N, np.inf)
    info = {"theta": slice(0, M), "slack": slice(M, M + N)}
    if model.obs_point is not None and model.obs_frame is not None:
        # block structure for structure-exploiting solvers (colmap_linf.solvers.fast_ipm): observation p owns
        # rows 4p..4p+3 and 4N+p, its slack column M+p, the 3 columns of its point and of its frame (-1: fixed);
        # a rig model's scale column (theta's last) touches every observation
        info["blocks"] = slack_blocks_info(model)
        if model.layout.scale_column >= 0:  # the rig scale lambda: one dense border column (the last of theta)
            info["blocks"]["scale_column"] = int(model.layout.scale_column)
    rows = model.observation_rows() if "blocks" in info else None
    if rows is None:
        return LinearProgram(c, matrix(), b_ub, lb, ub, info=info)
    # the rows per observation for the fast solver; the sparse matrix only when another backend asks
    return LinearProgram(c, matrix, b_ub, lb, ub, info=info, slack_blocks=SlackBlocks(rows, sigma, norm, layout_cache))
