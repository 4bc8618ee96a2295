"""``fast``: a primal-dual interior-point method specialised to the L1-slack LP.

The LP of :func:`colmap_linf.problem.build_slack_lp` has the structure of bundle
adjustment: observation ``p`` owns four residual rows and one depth row, its
own slack ``s_p``, and touches only the 3 columns of its point and the 3 of its
frame's translation. This backend runs Mehrotra's predictor-corrector method
on ``min c.x  s.t.  A x + z = b, z >= 0, s >= 0`` (infeasible start, separate
primal and dual step lengths) and solves each Newton system

    (A' D A + diag(0, D_s)) dx = r

by block elimination, vectorized over observations (no Python loop per
observation or point):

1. slacks: ``H_ss`` is diagonal, one entry per observation; eliminating it
   leaves one 6x6 block per observation on (point, frame);
2. points: the 3x3 point blocks are factored by a batched closed-form 3x3
   Cholesky;
3. frames: the Schur complement ``S = K_ff - sum_j V_j' V_j`` (3 x free
   frames, ``V_j = L_j^-1 K_pf,j``) is assembled densely (BLAS) when frames
   share many points, sparsely otherwise, and factored with a dense Cholesky
   (3F <= 3000) or a sparse LU;
4. back-substitution for frames, then points, then slacks.

A rig model's scale column ``lambda`` (``lp.info['blocks']['scale_column']``, theta's last column, in every
observation's rows) is eliminated last: the border of the frame Schur system, one extra structured solve per
factorization (:class:`_BorderedSolver`). A Dinkelbach step (:func:`colmap_linf.problem.build_dinkelbach_lp`)
has the same layout with the level ``t`` as that border column, an objective coefficient on it, and one dense
last row (its depth budget, ``lp.info['blocks']['dense_rows']``): the row's slack and multiplier live in
:class:`_DenseRow`, and the row is eliminated together with the border (a 2x2 Schur system). Such an LP is only
solved to optimality (no ``objective_target``).

Stopping rule (``tol`` = ``SolverOptions.tolerance``, default 1e-8)::

    ||A x + z - b||_inf <= tol (1 + ||b||_inf)          primal feasibility
    ||A'y + c - y_s||_inf <= tol (1 + ||c||_inf)         dual feasibility
    |c.x + b.y| <= tol (1 + |c.x|)                       duality gap

Mehrotra's centring target ``sigma mu`` is kept >= ``MU_FLOOR tol (1 + |c.x|) / m``
(``m`` complementarity pairs): below it the duality gap is met by the
complementarity alone, and letting ``mu`` fall further made ``A'DA`` so badly
scaled that the dual residual grew instead of converging (docs/fast_solver.md,
"Centring floor"). With the kernels (compiled, or numba's) each pass over the observations runs
as chunks on threads (:mod:`._chunks`; the same bits on any number of threads).

A solve to optimality that does not meet the rule (the iteration limit, or no better iterate for
``ALMOST_PATIENCE`` iterations once one came within ``ALMOST_FACTOR`` x tol of it) returns its best iterate
as ``ALMOST_OPTIMAL`` when there is one (:class:`_BestIterate`; the crops of cup_orbit_video, whose dual
residual jumps from 4e-8 to 1e-6 .. 4e-4 next to the optimum).

Primal infeasibility is reported (``INFEASIBLE``) on a Farkas certificate:
``y >= 0``, ``||A'y - y_s||_inf <= 1e-8 * (-b.y)``. The objective is >= 0 for
the recognised LPs (weights >= 0), so they are never unbounded. An LP without
the block structure, or a stall, a numerical failure or the iteration limit with
no best iterate within ``ALMOST_FACTOR`` x tol, makes :class:`FastIPMBackend`
fall back to Clarabel, with the reason logged at info level.

Decisions (``SolverOptions.objective_target = t``; the L-inf levels): each
iteration checks for a primal witness (theta with its cheapest feasible
slacks, every row holding with a margin of 1e-12 (1 + max|b|), objective
<= t: ``BELOW_TARGET``) and, once the dual residual is below 1e-5 and the
iterate's dual objective above ``t + 10 tol (1 + |.|)``, for a dual bound: the
iterate ``y`` projected onto ``A_theta' y = 0`` with the weights ``y^2`` (one
extra factorization, up to 4 refinement solves, clipped at 0), scaled so that
``w + A_s' y >= 0``; accepted when ``||A_theta' y||_inf <= 1e-3 tol`` and
``-b.y > t + 10 tol (1 + |-b.y|)`` (``ABOVE_TARGET``, ``dual_bound`` = -b.y).
Without a decision at the iteration limit it returns ``ITERATION_LIMIT`` (no
fallback): the caller chooses what to do.
"""

from __future__ import annotations

import contextlib
import os
import time
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np
import scipy.sparse as sp

from ..log import logger
from ..problem.lp import LinearProgram, SlackBlocks
from ..problem.residuals import observation_slots
from ._chunks import chunk_bounds, each_chunk, kernel_threads
from .base import BackendCapabilities, SolverBackend, SolverOptions, SolverResult, SolverStatus

ROWS = 5  # rows per observation: 4 residual rows, then its depth row
DENSE_SCHUR_MAX = 3000  # dense Cholesky of the frame Schur complement up to this size
DENSE_ASSEMBLY_BYTES = 600e6  # largest dense (3P x 3F) point-frame coupling matrix
INFEASIBILITY_TOL = 1e-8  # Farkas certificate: ||A'y|| <= this * (-b.y)
STEP_FRACTION = 0.995  # fraction of the step to the boundary
MU_FLOOR = 0.1  # centring floor: sigma mu >= MU_FLOOR tol (1 + |c.x|) / m (_ipm; docs/fast_solver.md)
EXTRACT_CHUNK = 100_000  # observations per chunk when reading the LP matrix
SINGLE_THREAD_MAX = 1500  # frame systems up to this size use one BLAS thread (needs threadpoolctl) ...
SINGLE_THREAD_FLOPS = 2e8  # ... unless the dense assembly Vd'Vd (3P x 3F, syrk: 3P (3F)^2 / 2 flops) is larger
PAIRWISE_COST_FACTOR = 5.0  # numba's pair-by-pair Schur assembly costs this many times more per product than BLAS
SCHUR_CHUNK_PRODUCTS = 20_000  # 3x3 block products per thread of the pair-by-pair Schur assembly at least
# per-observation kernels: "auto" = the compiled extension colmap_linf._ckernels (built when the package is
# installed), else numba when importable (the `fast` extra), else numpy; "c" / "numba" / "numpy" force one
KERNELS = os.environ.get("COLMAP_LINF_FAST_KERNELS", "auto")


_KERNELS_BROKEN = []  # the RuntimeError of a failed numba kernel import (logged once; later solves skip the import)


def _load_kernels():
    """The kernel module (the compiled one, else numba's), or None (neither available, or KERNELS == "numpy")."""
    if KERNELS == "numpy":
        return None
    if KERNELS in ("auto", "c"):
        try:
            from .. import _ckernels
        except ImportError:
            if KERNELS == "c":
                raise
        else:
            return _ckernels
    if _KERNELS_BROKEN and KERNELS != "numba":
        return None
    try:
        from . import _fast_kernels
    except ImportError:
        if KERNELS == "numba":
            raise
        return None
    except RuntimeError as exc:  # numba raises RuntimeError("cannot cache function ...") when no cache dir is writable
        if KERNELS == "numba":
            raise
        logger.info("fast solver: numba kernels unavailable (%s); using the numpy path", exc)
        _KERNELS_BROKEN.append(exc)
        return None
    return _fast_kernels


def load_kernels():
    """The kernel module of this solver (compiled, else numba's), or None (neither available, or the numpy path
    forced by ``COLMAP_LINF_FAST_KERNELS=numpy``): the policy the decision stage's kernel follows too."""
    return _load_kernels()


class NotRecognised(Exception):
    """The LP lacks the block structure this solver exploits."""


@dataclass
class _Blocks:
    """The LP as per-observation dense blocks (observation index last).

    The 5 rows of an observation are ``G = T Bas``: ``Bas`` (r, 6) holds r
    basis rows (r = 3: the residual rows 0 and 2 and the depth row, which span
    the other two for both norms), ``T`` (5, r) the coefficients. Every
    per-observation product goes through the small basis.
    """

    N: int
    P: int
    F: int  # free frames; frame index F is a dummy for observations of fixed frames
    M: int  # theta columns = 3F + 3P
    Bas: np.ndarray  # (r, 6, N) basis rows on the slots (point xyz, frame xyz)
    T: np.ndarray  # (5, r, N) coefficients of the 5 rows (4 residual, depth) in the basis
    coef: list  # the nonzero entries of T as (k, a, value): value 1.0, -1.0 or an (N,) array
    E: np.ndarray  # (4, N) slack coefficient of the residual rows
    b: np.ndarray  # (5, N) right-hand sides
    w: np.ndarray  # (N,) objective weight of each slack
    idx6: np.ndarray  # (6, N) column of each slot in theta, M for a fixed frame (padding)
    point: np.ndarray  # (N,) point index
    frame: np.ndarray  # (N,) free frame index, or F
    pair: np.ndarray  # (N,) index of the observation's (point, frame) pair
    pair_point: np.ndarray  # (Q,)
    pair_frame: np.ndarray  # (Q,)
    pairs_are_obs: bool  # every (point, frame) pair has exactly one observation
    dense_schur: bool  # assemble S with dense BLAS (frames share many points)
    order: np.ndarray | None = None  # internal observation i is the LP's observation order[i] (None: same order)
    nb: object = None  # kernel module (compiled, or numba's), or None for the numpy path
    BasT: np.ndarray | None = None  # (N, 3, 6) observation-first copy of Bas (kernel path)
    T13: np.ndarray | None = None  # (N, 2, 3) rows 1 and 3 of T (rows 0, 2, 4 are the basis) (kernel path)
    ET: np.ndarray | None = None  # (N, 4) observation-first copy of E (kernel path)
    pcol: np.ndarray | None = None  # (N,) first theta column of the observation's point (kernel path)
    fcol: np.ndarray | None = None  # (N,) first theta column of its frame, -1 for a fixed frame (kernel path)
    pair_start: np.ndarray | None = None  # (P + 1,) first pair of each point (pairs sorted by point)
    chunks: np.ndarray | None = None  # (K + 1,) observation offsets of the kernel passes' chunks (kernel path)
    pair_chunks: np.ndarray | None = None  # (K + 1,) the same chunks as pair offsets (pair_v; kernel path)
    point_chunks: np.ndarray | None = None  # (K + 1,) ... and as point offsets (dense_v; kernel path)
    schur_work: np.ndarray | None = None  # (F,) cumulative work of schur_dense_pairs' block rows (_schur_work;
    # computed by _extract for the pairwise path, else when first needed)
    # a rig model's scale column (theta's last, M = core.M + 1): its coefficients in the 5 rows of every
    # observation (5, N), and the blocks without it (``core``, which the structured solvers factor)
    border: np.ndarray | None = None
    core: _Blocks | None = None
    border_c: float = 0.0  # objective coefficient of the border column (a Dinkelbach step's level t; 0 for lambda)
    row: np.ndarray | None = None  # one dense last row ``row.theta <= row_b`` over theta, border included (the
    row_b: float = 0.0  # depth budget of a Dinkelbach step, problem.build_dinkelbach_lp), or None
    scratch: dict | None = None  # the factorizations' temporaries (_scratch): the layout's, shared by its LPs

    def to_internal(self, x: np.ndarray) -> np.ndarray:
        """An LP vector [theta, s] in the internal observation order."""
        x = np.array(x, float)
        if self.order is not None:
            x[self.M:] = x[self.M:][self.order]
        return x

    def to_lp(self, x: np.ndarray) -> np.ndarray:
        """An internal [theta, s] in the LP's variable order."""
        if self.order is not None:
            s = np.empty(self.N)
            s[self.order] = x[self.M:]
            x = np.concatenate([x[: self.M], s])
        return x

    # ---------------- operators ----------------
    def gather(self, theta: np.ndarray) -> np.ndarray:
        """theta -> (6, N) values of each observation's point and frame columns."""
        return np.concatenate([theta, np.zeros(3)])[self.idx6]

    def scatter(self, g6: np.ndarray) -> np.ndarray:
        """(6, N) per-observation column values -> summed theta (M,)."""
        return np.bincount(self.idx6.ravel(), weights=g6.ravel(), minlength=self.M + 3)[: self.M]

    def rows(self, theta: np.ndarray, s: np.ndarray) -> np.ndarray:
        """A x as (5, N)."""
        if self.border is not None:
            out = self.core.rows(theta[:-1], s)
            out += self.border * theta[-1]
            return out
        if self.nb is not None:
            out = np.empty((ROWS, self.N))
            theta, s = np.ascontiguousarray(theta, float), np.ascontiguousarray(s, float)
            each_chunk(self.chunks, lambda c, lo, hi: self.nb.rows(self.BasT, self.T13, self.ET, self.pcol, self.fcol,
                                                                   theta, s, out, lo, hi))
            return out
        bv = _contract(self.Bas, self.gather(theta))  # (r, N)
        out = np.zeros((ROWS, self.N))
        for k, a, v in self.coef:
            out[k] += bv[a] if v is ONE else (-bv[a] if v is MINUS_ONE else v * bv[a])
        out[:4] += self.E * s
        return out

    def rows_t(self, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A' y for y (5, N): (theta part (M,), slack part (N,))."""
        if self.border is not None:
            gt, gs = self.core.rows_t(y)
            return np.append(gt, np.sum(self.border * y)), gs
        if self.nb is not None:
            gt, gs = np.empty(self.M), np.empty(self.N)
            self.nb.rows_t(self.BasT, self.T13, self.ET, self.pcol, self.fcol, np.ascontiguousarray(y), gt, gs)
            return gt, gs
        ty = np.zeros((self.Bas.shape[0], self.N))
        for k, a, v in self.coef:
            ty[a] += y[k] if v is ONE else (-y[k] if v is MINUS_ONE else v * y[k])
        return self.scatter(_contract_t(self.Bas, ty)), np.einsum("kn,kn->n", self.E, y[:4])


ONE, MINUS_ONE = object(), object()  # markers of unit coefficients in _Blocks.coef


def _sparse_coef(T: np.ndarray) -> list:
    """The entries of T (5, r, N) that are not zero for every observation; +-1 columns as markers."""
    out = []
    for k in range(T.shape[0]):
        for a in range(T.shape[1]):
            col = T[k, a]
            if np.all(col == 0):
                continue
            out.append((k, a, ONE if np.all(col == 1) else (MINUS_ONE if np.all(col == -1) else col)))
    return out


def _contract(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """out[a] = sum_i A[a, i] v[i] for A (m, n, N), v (n, N)."""
    out = A[:, 0] * v[0]
    for i in range(1, A.shape[1]):
        out += A[:, i] * v[i]
    return out


def _contract_t(A: np.ndarray, v: np.ndarray) -> np.ndarray:
    """out[i] = sum_a A[a, i] v[a] for A (m, n, N), v (m, N)."""
    out = A[0] * v[0]
    for a in range(1, A.shape[0]):
        out += A[a] * v[a]
    return out


def _basis(G: np.ndarray):
    """Factor the (5, 6, N) rows as T Bas with Bas = rows (0, 2, 4); (G, identity) if they do not span."""
    N = G.shape[2]
    Bas = G[[0, 2, 4]]
    gram = np.empty((3, 3, N))
    for a in range(3):
        for c in range(a, 3):
            gram[a, c] = gram[c, a] = np.einsum("in,in->n", Bas[a], Bas[c])
    L = _chol3(gram)
    T = np.zeros((5, 3, N))
    T[0, 0] = T[2, 1] = T[4, 2] = 1.0
    ok = np.all(L[0] < 1e60) and np.all(L[2] < 1e60) and np.all(L[5] < 1e60)
    for k in (1, 3):
        rhs = np.stack([np.einsum("in,in->n", Bas[a], G[k]) for a in range(3)])
        T[k] = _bwd3(L, _fwd3(L, rhs))
        for a in range(3):  # snap round-off: exact 0 / +-1 coefficients let the products skip them
            for target in (0.0, 1.0, -1.0):
                if np.all(np.abs(T[k, a] - target) <= 1e-13):
                    T[k, a] = target
        fit = G[k] - _contract_t(Bas, T[k])
        ok = ok and bool(np.all(np.abs(fit) <= 1e-12 * (1.0 + np.abs(G[k]).max(axis=0))))
    if ok:
        return np.ascontiguousarray(Bas), T
    T = np.zeros((5, 5, N))
    for k in range(5):
        T[k, k] = 1.0
    return G, T


@dataclass(frozen=True, eq=False)
class _Layout:
    """What :func:`_extract` derives from the observations' point and frame columns alone: the internal order
    and everything indexed by it. The same for every slack LP on one residual model, so a sequence of them (the
    L-inf levels) keeps it in ``SlackBlocks.layout_cache`` and lays it out once."""

    sizes: tuple  # (P, F, number of frame columns) and ...
    pcol_lp: np.ndarray  # ... (N,) the LP's point and frame columns, in LP order: what the layout was made from
    fcol_lp: np.ndarray
    order: np.ndarray | None  # internal observation i is the LP's order[i] (None: the LP order)
    point: np.ndarray
    frame: np.ndarray
    pcol: np.ndarray
    fcol: np.ndarray  # (internal order; -1 for a fixed frame, as the LP's)
    pair: np.ndarray
    pair_point: np.ndarray
    pair_frame: np.ndarray
    dense: bool
    pair_start: np.ndarray | None = None  # kernel path: see _Blocks
    chunks: np.ndarray | None = None
    point_chunks: np.ndarray | None = None
    pair_chunks: np.ndarray | None = None
    schur_work: np.ndarray | None = None
    scratch: dict | None = None  # the factorizations' temporaries (_scratch), reused by the cached layout's LPs

    def fits(self, sizes: tuple, pcol: np.ndarray, fcol: np.ndarray) -> bool:
        return sizes == self.sizes and np.array_equal(pcol, self.pcol_lp) and np.array_equal(fcol, self.fcol_lp)


def _layout(P: int, F: int, nfc: int, pcol: np.ndarray, fcol: np.ndarray, nb) -> _Layout:
    """The internal order, sorted by (point, frame) so that the accumulation into point and (point, frame)
    blocks walks memory in order, the pairs on it, and (for the kernels) the chunks and the Schur work."""
    N = len(pcol)
    point = (pcol - nfc) // 3
    frame = np.where(fcol >= 0, fcol // 3, F)
    key = point * (F + 1) + frame
    order = np.argsort(key, kind="stable")
    if not np.any(order != np.arange(N)):
        order = None
    pcol_lp, fcol_lp = pcol, fcol
    fcol = np.where(fcol >= 0, fcol, -1)
    if order is not None:
        key, point, frame, pcol, fcol = (v[order] for v in (key, point, frame, pcol, fcol))
    new_pair = np.ones(N, bool)  # key is sorted now (the internal order): its distinct values start where it changes
    np.not_equal(key[1:], key[:-1], out=new_pair[1:])
    uniq, pair = key[new_pair], np.cumsum(new_pair) - 1
    pair_point, pair_frame = uniq // (F + 1), uniq % (F + 1)
    dense = _dense_schur(P, F, pair_point, nb)
    out = _Layout((P, F, nfc), pcol_lp, fcol_lp, order, point, frame, pcol, fcol, pair.ravel(), pair_point,
                  pair_frame, dense)
    if nb is None:
        return out
    pair_start = np.searchsorted(pair_point, np.arange(P + 1)).astype(np.int64)
    chunks = chunk_bounds(point)
    point_chunks = np.concatenate([[0], point[chunks[1:-1]], [P]]).astype(np.int64)
    work = _schur_work(pair_start, pair_point, pair_frame, F) if not dense and 0 < 3 * F <= DENSE_SCHUR_MAX else None
    return replace(out, pair_start=pair_start, chunks=chunks, point_chunks=point_chunks,
                   pair_chunks=pair_start[point_chunks], schur_work=work)


def _cached_layout(A, P: int, F: int, nfc: int, pcol: np.ndarray, fcol: np.ndarray, nb) -> _Layout:
    """:func:`_layout`, kept in the LP's ``SlackBlocks.layout_cache`` when it has one (checked against the
    LP's point and frame columns before it is used)."""
    cache = A.layout_cache if isinstance(A, SlackBlocks) else None
    slot = ("fast", nb is not None)
    layout = cache.get(slot) if cache is not None else None
    if layout is None or not layout.fits((P, F, nfc), pcol, fcol):
        layout = _layout(P, F, nfc, pcol, fcol, nb)
        if cache is not None:
            layout = cache[slot] = replace(layout, scratch={})
    return layout


def _extract(lp: LinearProgram, nb=None) -> _Blocks:
    """Check the LP has the slack-LP block structure and lay it out per observation (for the
    kernels ``nb`` directly in their observation-first layout, when the 3-row basis exists)."""
    M, N, P, F, nfc, pcol, fcol = _check_layout(lp)
    bordered = int(lp.info["blocks"].get("scale_column", -1)) >= 0  # M: theta without that last column
    w, b, border_c = _check_objective_bounds(lp, M + bordered, N)
    A, border, row = _matrix(lp, M, N, bordered)
    # internal order: observations sorted by (point, frame) (_layout); B.order maps back (slack of LP
    # observation order[i] = s[i])
    lay = _cached_layout(A, P, F, nfc, pcol, fcol, nb)
    order = lay.order
    # the kernels write the blocks in the internal order (no reordered copy: the peak memory of a large LP)
    kernel_blocks = None
    if nb is not None:
        if not isinstance(A, SlackBlocks):
            kernel_blocks = _read_blocks_kernels(A, N, M, pcol, fcol, nb, order)
        elif hasattr(nb, "slack_basis"):  # (a compiled module built from older sources lacks it: the numpy path)
            kernel_blocks = _slack_basis_kernels(A, N, lay, nb)
    numpy_blocks = None
    if kernel_blocks is None:
        G, E = _read_blocks(A, N, M, pcol, fcol)
        Bas, T = _basis(G)
        del G
        numpy_blocks = (Bas, T, E) if order is None else tuple(v[..., order] for v in (Bas, T, E))
    if order is not None:
        b, w = b[..., order], w[order]
        border = None if border is None else np.ascontiguousarray(border[:, order])
    common = dict(b=np.ascontiguousarray(b), w=np.ascontiguousarray(w), point=lay.point, frame=lay.frame,
                  pair=lay.pair, pair_point=lay.pair_point, pair_frame=lay.pair_frame,
                  pairs_are_obs=len(lay.pair_point) == N, dense_schur=lay.dense, order=order)
    if kernel_blocks is None:
        Bas, T, E = numpy_blocks
        idx6 = np.concatenate([lay.pcol[None] + np.arange(3)[:, None],
                               np.where(lay.fcol >= 0, lay.fcol, M)[None] + np.arange(3)[:, None]])
        out = _Blocks(N, P, F, M, np.ascontiguousarray(Bas), np.ascontiguousarray(T), _sparse_coef(T),
                      np.ascontiguousarray(E), idx6=idx6, **common)
    else:
        BasT, T13, ET = kernel_blocks
        out = _Blocks(N, P, F, M, None, None, [], None, idx6=None, nb=nb, BasT=BasT, T13=T13, ET=ET, pcol=lay.pcol,
                      fcol=lay.fcol, pair_start=lay.pair_start, chunks=lay.chunks, point_chunks=lay.point_chunks,
                      pair_chunks=lay.pair_chunks, schur_work=lay.schur_work, scratch=lay.scratch, **common)
    if border is None:
        return out
    return replace(out, M=M + 1, border=border, core=out, border_c=border_c, row=row,
                   row_b=float(lp.b_ub[ROWS * N]) if row is not None else 0.0)


def _matrix(lp: LinearProgram, M: int, N: int, bordered: bool):
    """(the rows per observation: ``lp.slack_blocks`` or the sparse matrix without the border column and the
    dense row; the border column as (5, N) or None; the dense row's theta part or None)."""
    if lp.slack_blocks is not None and not bordered:  # the rows per observation: no sparse matrix to read
        return lp.slack_blocks, None, None
    A, border, row = lp.A_ub.tocsr(), None, None
    if not A.has_canonical_format:
        A = A.copy()
        A.sum_duplicates()
    if lp.num_constraints > ROWS * N:  # the dense last row (only with a border: _check_layout)
        A, row = _split_row(A, M + 1, N)
    if bordered:
        A, border = _split_border(A, M, N)
    return A, border, row


def _split_row(A: sp.csr_matrix, Mt: int, N: int):
    """(A without its last row, that row's theta part (Mt,)): the dense row of a Dinkelbach step, which must
    not touch the slacks."""
    last = A[ROWS * N:].toarray().ravel()
    if np.any(last[Mt:] != 0) or not np.all(np.isfinite(last)):
        raise NotRecognised("the dense row touches the slacks or is not finite")
    return A[: ROWS * N].tocsr(), np.ascontiguousarray(last[:Mt])


def _split_border(A: sp.csr_matrix, col: int, N: int):
    """(A without column ``col``, that column as (5, N): the 4 residual rows, then the depth row, of each
    observation). The rig scale lambda touches every observation; the rest keeps the block structure."""
    a = A[:, [col]].toarray().ravel()
    keep = np.concatenate([np.arange(col), np.arange(col + 1, A.shape[1])])
    border = np.empty((ROWS, N))
    border[:4] = a[: 4 * N].reshape(N, 4).T
    border[4] = a[4 * N:]
    if not np.all(np.isfinite(border)):
        raise NotRecognised(_READ_ERRORS[3])
    Ak = A[:, keep].tocsr()
    Ak.sort_indices()
    return Ak, border


def _check_layout(lp: LinearProgram):
    """(M, N, P, F, number of frame columns, point column, frame column of each observation) from
    ``lp.info``, checked against the LP's size; NotRecognised when the LP is not a slack LP. M counts the
    frame and point columns only (not a rig scale column, ``info['blocks']['scale_column']``)."""
    blk = lp.info.get("blocks")
    if blk is None:
        raise NotRecognised("the LP carries no block structure (info['blocks'])")
    th, sl = lp.info.get("theta"), lp.info.get("slack")
    if not isinstance(th, slice) or not isinstance(sl, slice):
        raise NotRecognised("the LP has no theta/slack slices")
    M, N = th.stop, sl.stop - sl.start
    if th.start != 0 or sl.start != M or sl.stop != lp.num_variables or int(blk.get("rows_per_obs", 0)) != 4:
        raise NotRecognised("the variables are not [theta, one slack per observation]")
    scale_column = int(blk.get("scale_column", -1))
    if scale_column >= 0:  # the rig scale: theta's last column, eliminated last (the border of the Schur system)
        if scale_column != M - 1:
            raise NotRecognised("the scale column is not the last theta column")
        M -= 1
    dense = int(blk.get("dense_rows", 0))  # a Dinkelbach step's depth budget: one dense last row, with the border
    if dense not in (0, 1) or (dense and scale_column < 0):
        raise NotRecognised("dense rows other than one next to a border column")
    if lp.num_constraints != ROWS * N + dense or N == 0:
        raise NotRecognised("the LP does not have 4 residual rows and 1 depth row per observation")
    pcol = np.asarray(blk["obs_point_col"], np.int64)
    fcol = np.asarray(blk["obs_frame_col"], np.int64)
    nfc = int(blk["num_frame_columns"])
    if len(pcol) != N or len(fcol) != N or nfc % 3 or (M - nfc) % 3:
        raise NotRecognised("the block structure does not match the LP size")
    if np.any(pcol < nfc) or np.any((pcol - nfc) % 3) or np.any(pcol + 3 > M) or np.any(fcol >= nfc) \
            or np.any((fcol >= 0) & (fcol % 3 != 0)):
        raise NotRecognised("point/frame columns are not 3-blocks of frames then points")
    F, P = nfc // 3, (M - nfc) // 3
    return M, N, P, F, nfc, pcol, fcol


def _check_objective_bounds(lp: LinearProgram, M: int, N: int):
    """(slack weights w (N,), right-hand sides b (5, N), the border column's objective coefficient);
    NotRecognised unless the objective is a nonnegative weighted sum of the slacks (plus a multiple of the
    border column, theta's last, when there is one), theta is free, the slacks >= 0 and b finite."""
    cc = np.asarray(lp.c, float)
    w = cc[M:]
    bordered = int(lp.info["blocks"].get("scale_column", -1)) >= 0
    border_c = float(cc[M - 1]) if bordered else 0.0
    if np.any(cc[: M - bordered] != 0) or np.any(w < 0) or not np.all(np.isfinite(w)) or not np.isfinite(border_c):
        raise NotRecognised("the objective is not a nonnegative weighted sum of the slacks")
    if not (np.all(np.isneginf(lp.lb[:M])) and np.all(lp.lb[M:] == 0) and np.all(np.isposinf(lp.ub))):
        raise NotRecognised("the bounds are not 'theta free, slack >= 0'")
    b = np.empty((ROWS, N))
    b[:4] = np.asarray(lp.b_ub[: 4 * N], float).reshape(N, 4).T
    b[4] = lp.b_ub[4 * N: ROWS * N]
    if not np.all(np.isfinite(b)) or not np.all(np.isfinite(lp.b_ub[ROWS * N:])):
        raise NotRecognised("the LP has non-finite coefficients")
    return w, b, border_c


def _dense_schur(P: int, F: int, pair_point: np.ndarray, nb) -> bool:
    """Assemble the frame Schur complement with dense BLAS (rather than pair by pair / sparse)?"""
    # dense BLAS assembly of S costs ~3P (3F)^2 / 2 (syrk), the pairwise one ~27 sum_j q_j^2 / 2 at a lower rate:
    # PAIRWISE_COST_FACTOR (measured 2026-12-12: the real kinect model, dense/pairwise cost ratio 13, runs 1.3x
    # faster pairwise; every point in every frame, ratio 1, 2.4x faster dense)
    q = np.bincount(pair_point, minlength=P).astype(float)
    dense_cost = 3.0 * P * (3.0 * (F + 1)) ** 2
    sparse_cost = 27.0 * float(np.sum(q * q)) * (PAIRWISE_COST_FACTOR if nb is not None else 20.0)
    return dense_cost <= sparse_cost and 9.0 * P * (F + 1) * 8 <= DENSE_ASSEMBLY_BYTES


def _schur_work(pair_start: np.ndarray, pair_point: np.ndarray, pair_frame: np.ndarray, F: int) -> np.ndarray:
    """(F,) the cumulative work of schur_dense_pairs' block rows: row fa gets one 3x3 product per pair
    (qb <= qa) of a point seen in fa, so its work is the sum of its pairs' ranks (+ 1) within their points."""
    rank = np.arange(len(pair_point)) - pair_start[pair_point]
    free = pair_frame < F
    return np.cumsum(np.bincount(pair_frame[free], weights=rank[free] + 1.0, minlength=F)[:F])


def _schur_frame_chunks(cumwork: np.ndarray, threads: int) -> np.ndarray:
    """(K + 1,) frame offsets that split schur_dense_pairs' block rows into K chunks of about equal work:
    K = threads, fewer when the work is below SCHUR_CHUNK_PRODUCTS products per chunk. Each entry of S is summed
    by one chunk, in point order, so the split (unlike the observation passes') may follow the threads: the
    bits are the same for any split."""
    F = len(cumwork)
    total = float(cumwork[-1]) if F else 0.0
    k = int(min(threads, max(1, total // SCHUR_CHUNK_PRODUCTS)))
    cuts = np.searchsorted(cumwork, total * np.arange(1, k) / k) + 1 if k > 1 else np.zeros(0, np.int64)
    return np.unique(np.concatenate([[0], np.minimum(cuts, F), [F]]).astype(np.int64))


_READ_ERRORS = {1: "a row touches a column outside its observation's point and frame",
                2: "a slack appears outside its own observation's residual rows",
                3: "the LP has non-finite coefficients"}


def _read_blocks_kernels(A, N: int, M: int, pcol, fcol, nb, order):
    """(BasT (N, 3, 6), T13 (N, 2, 3), ET (N, 4)) read by the kernels from the LP's CSR matrix (an LP given by
    its rows per observation goes to :func:`_slack_basis_kernels`), in the internal order ``order``
    (LP observation order[i] is internal observation i; None: the LP order), or None when the rows of some
    observation do not factor through the 3-row basis (the numpy path then handles the LP).

    EXTRACT_CHUNK observations at a time, read in LP order (the CSR rows in memory order) and written to
    their internal places: neither their (5, 6) blocks (240 bytes per observation) nor a reordered copy of
    the result are held for all observations at once (the peak memory of a large LP)."""
    n = min(N, EXTRACT_CHUNK)
    G, Bc, Tc, Ec = np.empty((n, ROWS, 6)), np.empty((n, 3, 6)), np.empty((n, 2, 3)), np.empty((n, 4))
    ET, BasT, T13 = np.empty((N, 4)), np.empty((N, 3, 6)), np.empty((N, 2, 3))
    place = np.arange(N)
    if order is not None:
        place[order] = np.arange(N)
    data = np.asarray(A.data, float)
    for lo in range(0, N, EXTRACT_CHUNK):
        hi = min(N, lo + EXTRACT_CHUNK)
        k = hi - lo
        code = nb.extract(A.indptr, A.indices, data, N, M, pcol, fcol, lo, hi, G[:k], Ec[:k])
        if code:
            raise NotRecognised(_READ_ERRORS[int(code)])
        if not nb.basis(G[:k], Bc[:k], Tc[:k]):
            return None
        dst = place[lo:hi]
        BasT[dst], T13[dst], ET[dst] = Bc[:k], Tc[:k], Ec[:k]
    return BasT, T13, ET


def _slack_basis_kernels(A: SlackBlocks, N: int, lay: _Layout, nb):
    """(BasT, T13, ET) of a slack LP given by its rows per observation, in the internal order, computed by the
    kernels from the residual model's rows (``nb.slack_basis``: ``SlackBlocks.block``'s values, then
    ``nb.basis``'s arithmetic; the same bits as reading the blocks) on the chunks of the observation passes;
    None when some observation's rows do not factor through the 3-row basis."""
    if A.norm not in ("inf", "1"):
        raise NotRecognised(f"norm {A.norm!r} is not a slack LP's")
    BasT, T13 = np.empty((N, 3, 6)), np.empty((N, 2, 3))
    rows, sigma = np.ascontiguousarray(A.rows, float), np.ascontiguousarray(A.sigma, float)
    order = np.zeros(0, np.int64) if lay.order is None else lay.order
    l1 = int(A.norm == "1")
    codes = np.zeros(len(lay.chunks) - 1, np.int64)

    def run(c, lo, hi):
        codes[c] = nb.slack_basis(rows, sigma, order, l1, lo, hi, BasT, T13)

    each_chunk(lay.chunks, run)
    if np.any(codes == 3):
        raise NotRecognised(_READ_ERRORS[3])
    if np.any(codes):
        return None
    return BasT, T13, np.full((N, 4), -1.0)


def _read_blocks(A, N: int, M: int, pcol, fcol):
    """Per-observation blocks G (5, 6, N) and slack coefficients E (4, N) from the CSR rows, or from the
    rows per observation (:class:`SlackBlocks`) (numpy)."""
    if isinstance(A, SlackBlocks):
        G = np.ascontiguousarray(A.block(0, N).transpose(1, 2, 0))
        if not np.all(np.isfinite(G)):
            raise NotRecognised(_READ_ERRORS[3])
        return G, np.full((4, N), -1.0)
    G = np.zeros((ROWS, 6, N))
    E = np.zeros((4, N))
    for o0 in range(0, N, EXTRACT_CHUNK):  # chunks of observations bound the temporaries' memory
        o1 = min(N, o0 + EXTRACT_CHUNK)
        for part, first_row in ((A[4 * o0: 4 * o1], 4 * o0), (A[4 * N + o0: 4 * N + o1], 4 * N + o0)):
            coo = part.tocoo()
            r, c, v = coo.row.astype(np.int64) + first_row, coo.col.astype(np.int64), coo.data
            res_row = r < 4 * N
            obs = np.where(res_row, r // 4, r - 4 * N)
            k = np.where(res_row, r % 4, 4)
            t = c < M
            ot, ct = obs[t], c[t]
            slot = observation_slots(ct, pcol[ot], fcol[ot])
            if np.any(slot < 0):
                raise NotRecognised(_READ_ERRORS[1])
            G[k[t], slot, ot] = v[t]
            os_, ks = obs[~t], k[~t]
            if np.any(c[~t] - M != os_) or np.any(ks == 4):
                raise NotRecognised(_READ_ERRORS[2])
            E[ks, os_] = v[~t]
    if not np.all(np.isfinite(G)) or not np.all(np.isfinite(E)):
        raise NotRecognised(_READ_ERRORS[3])
    return G, E


# ---------------- batched 3x3 Cholesky ----------------

def _chol3(K: np.ndarray):
    """Cholesky factors of a stack of SPD 3x3 matrices K (3, 3, P), as the 6 entries of L.

    A pivot that is not clearly positive is replaced by a huge one (the
    direction is dropped), as in Wright's modified Cholesky for IPMs.
    """
    scale = np.maximum(np.abs(K[0, 0]) + np.abs(K[1, 1]) + np.abs(K[2, 2]), 1e-300)
    big = 1e128

    def piv(x):
        return np.sqrt(np.where(x > 1e-15 * scale, x, big))

    l00 = piv(K[0, 0])
    l10 = K[1, 0] / l00
    l20 = K[2, 0] / l00
    l11 = piv(K[1, 1] - l10 * l10)
    l21 = (K[2, 1] - l20 * l10) / l11
    l22 = piv(K[2, 2] - l20 * l20 - l21 * l21)
    return l00, l10, l11, l20, l21, l22


def _fwd3(L, R: np.ndarray) -> np.ndarray:
    """Solve L Y = R for R (3, ..., P) (the block index last)."""
    l00, l10, l11, l20, l21, l22 = L
    y0 = R[0] / l00
    y1 = (R[1] - l10 * y0) / l11
    y2 = (R[2] - l20 * y0 - l21 * y1) / l22
    return np.stack([y0, y1, y2])


def _bwd3(L, R: np.ndarray) -> np.ndarray:
    """Solve L' X = R for R (3, ..., P)."""
    l00, l10, l11, l20, l21, l22 = L
    x2 = R[2] / l22
    x1 = (R[1] - l21 * x2) / l11
    x0 = (R[0] - l10 * x1 - l20 * x2) / l00
    return np.stack([x0, x1, x2])


def _coef_product(va, vc):
    """Product of two _Blocks.coef values (markers or arrays)."""
    if va is ONE:
        return vc
    if vc is ONE:
        return va
    if va is MINUS_ONE:
        return ONE if vc is MINUS_ONE else -vc
    if vc is MINUS_ONE:
        return -va
    return va * vc


class _NormalSolver:
    """Factorization of A' D A + diag(0, D_s) by slack, point and frame elimination."""

    def __init__(self, B: _Blocks, D: np.ndarray, Ds: np.ndarray, reg: float = 0.0):
        self.B = B
        W = self._eliminate_slacks(D, Ds)
        Kpp, Kff, Kpf = self._blocks(W)
        if reg > 0:
            Kpp += reg * np.eye(3)[:, :, None]
        self.L = _chol3(Kpp)
        Lq = [x[B.pair_point] for x in self.L]
        self.V = _fwd3(Lq, Kpf)  # (3, 3, Q): L_j^-1 K_pf for every (point, frame) pair
        self.S_factor = None
        if B.F == 0:
            return
        self.S_factor = self._factor_schur(self._schur(Kff, reg))

    def _eliminate_slacks(self, D: np.ndarray, Ds: np.ndarray) -> np.ndarray:
        """Set ``Hss`` and ``u`` (the theta-slack coupling on the 6 slots); W = T' D T - ut ut' / Hss (r, r, N)."""
        B = self.B
        r = B.Bas.shape[0]
        self.Hss = np.einsum("kn,kn->n", D[:4], B.E * B.E) + Ds
        # ut = T' D E (basis coefficients of the theta-slack coupling), W = T' D T - ut ut' / Hss (r x r)
        DE = D[:4] * B.E
        ut = np.zeros((r, B.N))
        W = np.zeros((r, r, B.N))
        by_row = [[(a, v) for k2, a, v in B.coef if k2 == k] for k in range(ROWS)]
        for k, a, v in B.coef:
            if k < 4:
                ut[a] += DE[k] if v is ONE else (-DE[k] if v is MINUS_ONE else v * DE[k])
        for k in range(ROWS):
            for i, (a, va) in enumerate(by_row[k]):
                for c, vc in by_row[k][i:]:
                    prod = _coef_product(va, vc)
                    W[a, c] += D[k] if prod is ONE else (-D[k] if prod is MINUS_ONE else prod * D[k])
        self.u = _contract_t(B.Bas, ut)  # (6, N)
        us = ut / self.Hss
        for a in range(r):
            for c in range(a, r):
                W[a, c] -= ut[a] * us[c]
                W[c, a] = W[a, c]
        return W

    def _blocks(self, W: np.ndarray):
        """The point (3, 3, P), free-frame (3, 3, F) and point-frame pair (3, 3, Q) blocks of Bas' W Bas."""
        B = self.B
        r = B.Bas.shape[0]
        WB = np.empty((r, 6, B.N))
        for a in range(r):
            WB[a] = W[a, 0] * B.Bas[0]
            for c in range(1, r):
                WB[a] += W[a, c] * B.Bas[c]
        Kpp = np.empty((3, 3, B.P))
        Kff = np.empty((3, 3, B.F + 1))
        Q = len(B.pair_point)
        Kpf = np.empty((3, 3, Q))
        for i in range(6):
            for j in range(i, 6):
                if i < 3 and j >= 3:
                    kij = np.einsum("an,an->n", B.Bas[:, i], WB[:, j])
                    if B.pairs_are_obs:
                        Kpf[i, j - 3, B.pair] = kij
                    else:
                        Kpf[i, j - 3] = np.bincount(B.pair, weights=kij, minlength=Q)
                    continue
                kij = np.einsum("an,an->n", B.Bas[:, i], WB[:, j])
                if j < 3:
                    Kpp[i, j] = Kpp[j, i] = np.bincount(B.point, weights=kij, minlength=B.P)
                else:
                    Kff[i - 3, j - 3] = Kff[j - 3, i - 3] = np.bincount(B.frame, weights=kij, minlength=B.F + 1)
        return Kpp, Kff[:, :, : B.F], Kpf

    def _schur(self, Kff: np.ndarray, reg: float):
        """The frame Schur complement S = K_ff - sum_j V_j' V_j (3F x 3F), dense or scipy sparse."""
        B = self.B
        Fd = 3 * B.F
        free = B.pair_frame < B.F
        Vf = self.V[:, :, free]
        pp, pf = B.pair_point[free], B.pair_frame[free]
        rows = (3 * pp[None, None, :] + np.arange(3)[:, None, None]) * np.ones((1, 3, 1), np.int64)
        cols = (3 * pf[None, None, :] + np.arange(3)[None, :, None]) * np.ones((3, 1, 1), np.int64)
        ff_rows = 3 * np.arange(B.F)[None, None, :] + np.arange(3)[:, None, None] + np.zeros((1, 3, 1), np.int64)
        ff_cols = 3 * np.arange(B.F)[None, None, :] + np.arange(3)[None, :, None] + np.zeros((3, 1, 1), np.int64)
        if B.dense_schur:
            Vd = np.zeros((3 * B.P, Fd))
            Vd[rows.ravel(), cols.ravel()] = Vf.ravel()
            S = -(Vd.T @ Vd)
            S[ff_rows.ravel(), ff_cols.ravel()] += Kff.ravel()
        else:
            Vs = sp.csr_matrix((Vf.ravel(), (rows.ravel(), cols.ravel())), shape=(3 * B.P, Fd))
            S = sp.csr_matrix((Kff.ravel(), (ff_rows.ravel(), ff_cols.ravel())), shape=(Fd, Fd)) - Vs.T @ Vs
        if reg > 0:
            S = S + reg * (np.eye(Fd) if isinstance(S, np.ndarray) else sp.identity(Fd))
        return S

    @staticmethod
    def _factor_schur(S):
        """Factor the frame Schur complement; a dense S is read from its lower triangle only."""
        n = S.shape[0]
        if n <= DENSE_SCHUR_MAX:
            from scipy.linalg import lapack

            Sd = S if isinstance(S, np.ndarray) else np.tril(S.toarray())
            # LAPACK reads Fortran order: the lower triangle of a C-ordered matrix is the upper one of its
            # transpose (a view, no copy)
            lower = 0 if Sd.flags.c_contiguous else 1
            Sf = Sd.T if lower == 0 else np.asfortranarray(Sd)
            c, info = lapack.dpotrf(Sf, lower=lower, clean=0, overwrite_a=0)
            if info == 0:
                return lambda r, c=c, lower=lower: lapack.dpotrs(c, r, lower=lower)[0]
            return _NormalSolver._semidefinite_schur(Sf, lower)
        Ss = sp.csc_matrix(S)
        try:
            from sksparse.cholmod import cholesky  # optional

            f = cholesky(Ss)
            return f
        except ImportError:
            pass
        from scipy.sparse.linalg import splu

        lu = splu(Ss, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0, options={"SymmetricMode": True})
        return lu.solve

    @staticmethod
    def _semidefinite_schur(Sf: np.ndarray, lower: int):
        """Solver for a frame Schur complement that is numerically only semidefinite (near a degenerate
        optimum): pivoted Cholesky (LAPACK dpstrf) of the Jacobi-scaled matrix, and the directions beyond its
        numerical rank dropped (set to 0), Wright's rule as for the point blocks. A shift of the diagonal
        (formerly 1e-14 x its largest entry) swamped the frames whose diagonal is 1e-9..1e-3 times smaller:
        their directions were wrong and the dual residual stalled (the cup model, docs/fast_solver.md)."""
        from scipy.linalg import lapack

        diag = np.diag(Sf).copy()
        if not np.all(np.isfinite(Sf[np.triu_indices_from(Sf)] if lower == 0 else Sf[np.tril_indices_from(Sf)])):
            raise np.linalg.LinAlgError("frame Schur complement is not finite")
        d = np.where(diag > 0, 1.0 / np.sqrt(np.where(diag > 0, diag, 1.0)), 0.0)  # a diagonal <= 0: dropped
        c, piv, rank, info = lapack.dpstrf(Sf * d[:, None] * d[None, :], lower=lower)
        if info < 0 or rank == 0:
            raise np.linalg.LinAlgError("frame Schur complement is not positive semidefinite")
        keep = piv[:rank] - 1
        c1 = np.asfortranarray(c[:rank, :rank])

        def solve(r, c1=c1, keep=keep, d=d, lower=lower):
            x = np.zeros_like(d)
            x[keep] = lapack.dpotrs(c1, (np.asarray(r, float) * d)[keep], lower=lower)[0]
            return x * d
        return solve

    def solve(self, r_theta: np.ndarray, r_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        B = self.B
        rt = r_theta - B.scatter(self.u * (r_s / self.Hss))
        Y = _fwd3(self.L, rt[3 * B.F:].reshape(B.P, 3).T)  # (3, P)
        dtheta = np.zeros(B.M)
        dt = np.zeros((3, B.F + 1))
        if B.F > 0:
            free = B.pair_frame < B.F
            rtf = rt[: 3 * B.F].reshape(B.F, 3).T  # (3, F)
            VY = np.einsum("abq,aq->bq", self.V[:, :, free], Y[:, B.pair_point[free]])
            for i in range(3):
                rtf[i] -= np.bincount(B.pair_frame[free], weights=VY[i], minlength=B.F)
            dtf = self.S_factor(rtf.T.ravel())
            dt[:, : B.F] = dtf.reshape(B.F, 3).T
            dtheta[: 3 * B.F] = dtf
        Vdt = np.einsum("abq,bq->aq", self.V, dt[:, B.pair_frame])
        Z = Y.copy()
        for i in range(3):
            Z[i] -= np.bincount(B.pair_point, weights=Vdt[i], minlength=B.P)
        dX = _bwd3(self.L, Z)
        dtheta[3 * B.F:] = dX.T.ravel()
        ds = (r_s - np.einsum("in,in->n", self.u, B.gather(dtheta))) / self.Hss
        return dtheta, ds


SCRATCH_MAX_BYTES = 32 << 20  # larger temporaries are allocated (and freed) per factorization, as before


def _scratch(B: _Blocks, name: str, shape: tuple) -> np.ndarray:
    """A float array of ``shape`` for a factorization's temporary (its values are not kept: the caller
    overwrites it), the same one for every factorization of the LP's layout (B.scratch): allocated and
    page-faulted once per sequence of LPs rather than once per factorization (the 45k scene's dk: the
    factorizations' minor page faults 61,000 -> 10,600). Up to SCRATCH_MAX_BYTES (at 1M observations Kpf and
    Vd are 72 MB each: kept, they would add to the peak of every later stage of the solve). Not for arrays a
    factorization keeps (another one, the dual bound's, is made while the IPM's is still in use)."""
    if B.scratch is None or 8 * int(np.prod(shape)) > SCRATCH_MAX_BYTES:
        return np.empty(shape)
    a = B.scratch.get(name)
    if a is None or a.shape != shape:
        a = B.scratch[name] = np.empty(shape)
    return a


class _KernelNormalSolver:
    """The same factorization as :class:`_NormalSolver`, with the numba kernels (block-first layouts)."""

    def __init__(self, B: _Blocks, D: np.ndarray, Ds: np.ndarray, reg: float = 0.0):
        self.B = B
        nb = B.nb
        Q = len(B.pair_point)
        self.Hss = np.empty(B.N)
        self.ut = np.empty((B.N, 3))  # theta-slack coupling in the 3-row basis
        Kpp = np.zeros((B.P, 3, 3))  # each point's and pair's blocks are written by one chunk
        Kpf = _scratch(B, "Kpf", (Q, 3, 3))
        Kpf.fill(0.0)
        Kff_chunks = np.empty((len(B.chunks) - 1, B.F + 1, 3, 3))  # frames: one partial sum per chunk
        D, Ds = np.ascontiguousarray(D), np.ascontiguousarray(Ds)
        each_chunk(B.chunks, lambda c, lo, hi: nb.assemble(B.BasT, B.T13, B.ET, D, Ds, B.point, B.frame, B.pair,
                                                           self.Hss, self.ut, Kpp, Kff_chunks[c], Kpf, lo, hi))
        Kff = _chunk_sum(Kff_chunks)
        self.L = np.empty((B.P, 6))
        nb.point_factor(Kpp, float(reg), self.L)
        self.V = np.empty((Q, 3, 3))
        each_chunk(B.pair_chunks, lambda c, lo, hi: nb.pair_v(self.L, Kpf, B.pair_point, self.V, lo, hi))
        Kpf = None  # free it before the Schur complement (peak memory; a layout's scratch stays, _scratch)
        self.S_factor = None
        if B.F == 0:
            return
        Fd = 3 * B.F
        if B.dense_schur:
            from scipy.linalg import blas

            Vd = _scratch(B, "Vd", (3 * B.P, Fd))
            each_chunk(B.point_chunks,
                       lambda c, lo, hi: nb.dense_v(self.V, B.pair_start, B.pair_frame, B.F, Vd, lo, hi))
            S = blas.dsyrk(-1.0, Vd.T, trans=0, lower=1)  # lower triangle of -Vd'Vd (Vd' is Fortran-ordered)
            del Vd  # (freed unless it is the layout's scratch, _scratch)
            idx = np.arange(Fd)
            rows = np.repeat(idx, 3)
            cols = (3 * (idx // 3)[:, None] + np.arange(3)[None]).ravel()
            S[rows, cols] += Kff[: B.F].ravel()
        elif Fd <= DENSE_SCHUR_MAX:
            S = np.empty((Fd, Fd))
            work = B.schur_work if B.schur_work is not None else _schur_work(B.pair_start, B.pair_point,
                                                                             B.pair_frame, B.F)
            each_chunk(_schur_frame_chunks(work, kernel_threads()),
                       lambda c, lo, hi: nb.schur_dense_pairs(self.V, B.pair_frame, B.pair_start, Kff, B.F, S, lo, hi))
        else:
            free = B.pair_frame < B.F
            Vf = self.V[free].transpose(1, 2, 0)
            pp, pf = B.pair_point[free], B.pair_frame[free]
            r3 = (3 * pp[None, None, :] + np.arange(3)[:, None, None]) * np.ones((1, 3, 1), np.int64)
            c3 = (3 * pf[None, None, :] + np.arange(3)[None, :, None]) * np.ones((3, 1, 1), np.int64)
            Vs = sp.csr_matrix((Vf.ravel(), (r3.ravel(), c3.ravel())), shape=(3 * B.P, Fd))
            f3 = np.arange(B.F)
            ff_r = (3 * f3[:, None, None] + np.arange(3)[None, :, None] + np.zeros((1, 1, 3), np.int64)).ravel()
            ff_c = (3 * f3[:, None, None] + np.arange(3)[None, None, :] + np.zeros((1, 3, 1), np.int64)).ravel()
            S = sp.csr_matrix((Kff[: B.F].ravel(), (ff_r, ff_c)), shape=(Fd, Fd)) - Vs.T @ Vs
        if reg > 0:
            S = S + reg * (np.eye(Fd) if isinstance(S, np.ndarray) else sp.identity(Fd))
        self.S_factor = _NormalSolver._factor_schur(S)

    def solve(self, r_theta: np.ndarray, r_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        B, nb = self.B, self.B.nb
        r_theta, r_s = np.ascontiguousarray(r_theta, float), np.ascontiguousarray(r_s, float)
        rt = np.empty(B.M)
        Y = np.empty((B.P, 3))
        rtf = np.empty(3 * B.F)
        nb.solve_forward(B.BasT, self.ut, self.Hss, B.pcol, B.fcol, self.L, self.V, B.pair_point, B.pair_frame, r_theta,
                         r_s, B.F, rt, Y, rtf)
        dtf = np.ascontiguousarray(self.S_factor(rtf), float).ravel() if B.F > 0 else np.zeros(0)
        dtheta, ds = np.empty(B.M), np.empty(B.N)
        nb.solve_backward(B.BasT, self.ut, self.Hss, B.pcol, B.fcol, self.L, self.V, B.pair_point, B.pair_frame, Y, dtf,
                          r_s, B.F, dtheta, ds)
        return dtheta, ds


class _BorderedSolver:
    """A' D A + diag(0, D_s) with the border column ``a`` (B.border) eliminated last, and B's dense row.

    ``[H0 h; h' k]`` with ``H0`` the structured matrix of ``B.core`` (factored by the slack, point and frame
    elimination), ``h = A0' D a`` and ``k = a' D a``: ``v = H0^-1 h`` once per factorization, the scalar Schur
    complement ``k - h'v`` (the border of the frame Schur system, one dense row and column), and per solve
    one structured solve ``u = H0^-1 r0``, ``lambda = (r_l - h'u) / (k - h'v)``, ``x0 = u - lambda v``.
    Without a dense row, a Schur scalar that is not clearly positive drops the lambda direction (Wright's rule,
    as for the points); with one, a 2x2 system that is singular or not finite fails the factorization.

    With the dense row ``rho`` (B.row, weight ``d = eta / z`` in the Newton matrix: ``+ d rho rho'``) the row
    and the border are eliminated together: ``xi = d rho'x`` is one more unknown, ``q = H0^-1 rho0`` one more
    structured solve per factorization, and per solve the 2x2 system ``[[k - h'v, rho_l - h'q],
    [rho_l - rho0'v, -1/d - rho0'q]] [lambda; xi] = [r_l - h'u; -rho0'u]``, ``x0 = u - lambda v - xi q``.
    Together, not one after the other: a Dinkelbach step's level t is nearly compensated by the scale of the
    scene (the depth budget pins it), so ``k - h'v`` alone falls to ~1e-12 k, lost to rounding (measured)."""

    def __init__(self, B: _Blocks, D: np.ndarray, Ds: np.ndarray, row_d: float | None = None):
        self.fac = _normal_solver(B.core, D, Ds)
        Da = D * B.border
        self.ht, self.hs = B.core.rows_t(Da)
        self.vt, self.vs = self.fac.solve(self.ht, self.hs)
        k = float(np.sum(Da * B.border))
        schur = k - float(self.ht @ self.vt) - float(self.hs @ self.vs)
        self.h_reduced = self._reduced(B) if B.nb is not None else None
        self.schur = schur if schur > 1e-15 * k else np.inf
        self.S2 = self.rho0 = None
        if row_d is not None:
            self.rho0, rho_l = B.row[:-1], float(B.row[-1])
            self.qt, self.qs = self.fac.solve(self.rho0, np.zeros(B.N))
            s12 = rho_l - float(self.rho0 @ self.vt)
            self.S2 = np.array([[schur, s12], [s12, -1.0 / row_d - float(self.rho0 @ self.qt)]])
            if not np.all(np.isfinite(self.S2)) or np.linalg.cond(self.S2) > 1e16:
                raise np.linalg.LinAlgError("the 2x2 system of the border and the dense row is singular")

    def _reduced(self, B: _Blocks) -> np.ndarray:
        """h with the slacks eliminated, for the kernels' fused directions: ht - Bas' ut hs / Hss."""
        C, f = B.core, self.fac
        g = np.empty(C.M)
        B.nb.solve_forward(C.BasT, f.ut, f.Hss, C.pcol, C.fcol, f.L, f.V, C.pair_point, C.pair_frame,
                           np.zeros(C.M), np.ascontiguousarray(self.hs), C.F, g, np.empty((C.P, 3)), np.empty(3 * C.F))
        return self.ht + g  # g = -Bas' ut hs / Hss (solve_forward with r_theta = 0)

    def border_steps(self, r_l: float, u_theta: np.ndarray) -> tuple[float, float]:
        """(lambda, xi) from ``r_l - h'u`` and ``u``'s theta part (xi = 0 without a dense row)."""
        if self.S2 is None:
            return r_l / self.schur, 0.0
        lam, xi = np.linalg.solve(self.S2, [r_l, -float(self.rho0 @ u_theta)])
        return float(lam), float(xi)

    def solve(self, r_theta: np.ndarray, r_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ut, us = self.fac.solve(r_theta[:-1], r_s)
        lam, xi = self.border_steps(float(r_theta[-1]) - float(self.ht @ ut) - float(self.hs @ us), ut)
        xt, xs = ut - lam * self.vt, us - lam * self.vs
        if xi:
            xt, xs = xt - xi * self.qt, xs - xi * self.qs
        return np.append(xt, lam), xs


def _normal_solver(B: _Blocks, D: np.ndarray, Ds: np.ndarray, row_d: float | None = None):
    """The factorization of ``A'DA + diag(0, D_s)`` (``+ row_d rho rho'`` for B's dense row ``rho``)."""
    if B.border is not None:
        return _BorderedSolver(B, D, Ds, row_d)
    return _KernelNormalSolver(B, D, Ds) if B.nb is not None else _NormalSolver(B, D, Ds)


def _step(v: np.ndarray, dv: np.ndarray) -> float:
    """Largest alpha in (0, 1] with v + alpha dv >= 0."""
    neg = dv < 0
    if not neg.any():
        return 1.0
    return float(min(1.0, np.min(-v[neg] / dv[neg])))


@dataclass(frozen=True)
class _Residuals:
    """What :func:`_residuals` returns: the residual vectors and the scalars of the stopping rules."""

    rp: np.ndarray  # A x + z - b
    rd_t: np.ndarray  # A'y + c - y_s, theta part
    rd_s: np.ndarray  # ... slack part
    max_rp: float  # max|rp|
    max_rd_s: float  # max|rd_s|
    pobj: float  # c.x
    by: float  # b.y
    zy: float  # z.y + s.ys
    max_slack_aty: float  # max|A'y slack part - ys|
    finite: bool


@dataclass(frozen=True)
class _Direction:
    """What :func:`_direction` returns: the Newton direction and the step lengths to the boundary."""

    theta: np.ndarray
    s: np.ndarray
    z: np.ndarray
    y: np.ndarray
    ys: np.ndarray
    primal_step: float
    dual_step: float
    row_dz: float = 0.0  # the dense row's slack and multiplier steps (_DenseRow.with_steps)
    row_deta: float = 0.0


def _chunk_sum(parts: np.ndarray) -> np.ndarray:
    """The per-chunk partial sums (K, ...) added in chunk order (one chunk: itself, no rounding)."""
    return parts[0] if len(parts) == 1 else parts.sum(axis=0)


class _ResidualPass(NamedTuple):
    """What :func:`_residual_pass` returns."""

    rp: np.ndarray  # (5, N) A x + z - b
    aty_theta: np.ndarray  # (M,) theta part of A'y
    rd_s: np.ndarray  # (N,) slack part of A'y + w - y_s
    scalars: np.ndarray  # the residual kernel's 7 scalars, combined over the chunks


class _ForwardPass(NamedTuple):
    """What :func:`_forward_pass` returns."""

    rs: np.ndarray  # (N,) the slack right-hand side
    acc: np.ndarray  # (M,) A_theta'(D rp - rc/z) plus the slack elimination, summed over the chunks


def _residual_pass(B: _Blocks, b, w, theta, s, z, y, ys) -> _ResidualPass:
    """The residual kernel chunk by chunk: rp, the theta part of A'y, rd_s, and the kernel's 7 scalars
    combined over the chunks (maxima for 0, 1, 5; sums for the others)."""
    K = len(B.chunks) - 1
    rp, gt, rd_s, out = np.empty((ROWS, B.N)), np.empty((K, B.M)), np.empty(B.N), np.empty((K, 7))
    theta, s = np.ascontiguousarray(theta, float), np.ascontiguousarray(s, float)
    each_chunk(B.chunks, lambda c, lo, hi: B.nb.residuals(B.BasT, B.T13, B.ET, B.pcol, B.fcol, b, w, theta, s, z, y,
                                                          ys, rp, gt[c], rd_s, out[c], lo, hi))
    total = _chunk_sum(out).copy()
    total[[0, 1, 5]] = out[:, [0, 1, 5]].max(axis=0)
    return _ResidualPass(rp, _chunk_sum(gt), rd_s, total)


def _residuals(B: _Blocks, theta, s, z, y, ys) -> _Residuals:
    """rp = A x + z - b, rd = A'y + c - y_s (theta part, slack part), and the scalars of the stopping rules."""
    if B.nb is not None and B.border is not None:  # the kernels on the core, b - a lambda for the border column a
        C, lam = B.core, float(theta[-1])
        ay = float(np.sum(B.border * y))
        rp, rd_t, rd_s, out = _residual_pass(C, B.b - lam * B.border, B.w, theta[:-1], s, z, y, ys)
        return _Residuals(rp, np.append(rd_t, ay + B.border_c), rd_s, float(out[0]), float(out[1]),
                          float(out[2]) + B.border_c * lam, float(out[3]) + lam * ay, float(out[4]), float(out[5]),
                          bool(np.isfinite(out[6] + ay)))
    if B.nb is not None:
        rp, rd_t, rd_s, out = _residual_pass(B, B.b, B.w, theta, s, z, y, ys)
        return _Residuals(rp, rd_t, rd_s, *(float(v) for v in out[:6]), bool(np.isfinite(out[6])))
    rp = B.rows(theta, s) + z - B.b
    gt, gs = B.rows_t(y)
    rd_s = gs + B.w - ys
    mp = float(np.max(np.abs(rp)))
    md = float(np.max(np.abs(rd_s)))
    zy = float(np.sum(z * y)) + float(s @ ys)
    pobj = float(B.w @ s)
    if B.border_c:
        gt[-1] += B.border_c
        pobj += B.border_c * float(theta[-1])
    return _Residuals(rp, gt, rd_s, mp, md, pobj, float(np.sum(B.b * y)), zy,
                      float(np.max(np.abs(gs - ys))), bool(np.isfinite(mp) and np.isfinite(md)))


def _direction(B, fac, D, rp, rd_t, rd_s, z, y, s, ys, rc, rcs, row=None, rc_row=0.0) -> _Direction:
    """Newton direction: (A'DA + D_s) dx = -rd - A'(D rp - rc/z) - [0; rcs/s], then dz, dy, dys (a rig
    model's border column: these products, with the kernels' own, and the bordered solve; a dense row
    (:class:`_DenseRow`, corrector target ``rc_row``): its part of the right-hand side, its rank-one term
    in the factorization (:class:`_BorderedSolver`), its slack and multiplier in the step lengths)."""
    if B.nb is not None:
        if B.border is None:
            return _direction_kernels(B, fac, D, rp, rd_t, rd_s, z, y, s, ys, rc, rcs)
        return _direction_border_kernels(B, fac, D, rp, rd_t, rd_s, z, y, s, ys, rc, rcs, row, rc_row)
    qt, qs = B.rows_t(D * rp - rc / z)
    if row is not None:
        qt += row.a * row.q(rc_row)
    dth, dsl = fac.solve(-rd_t - qt, -rd_s - qs - rcs / s)
    d = _direction_rest(B, dth, dsl, rp, z, y, s, ys, rc, rcs)
    return d if row is None else row.with_steps(d, rc_row)


def _direction_rest(B, dth, dsl, rp, z, y, s, ys, rc, rcs) -> _Direction:
    """dz, dy, dys and the step lengths from (dth, dsl) (numpy path)."""
    dzz = -rp - B.rows(dth, dsl)
    dy, dys = (-rc - y * dzz) / z, (-rcs - ys * dsl) / s
    return _Direction(dth, dsl, dzz, dy, dys, min(_step(z, dzz), _step(s, dsl)), min(_step(y, dy), _step(ys, dys)))


def _direction_kernels(B, fac, D, rp, rd_t, rd_s, z, y, s, ys, rc, rcs) -> _Direction:
    """_direction with the numba kernels: two passes over the observations around the point and frame solves."""
    nb = B.nb
    Y, rtf = np.empty((B.P, 3)), np.empty(3 * B.F)
    rc, rcs = np.ascontiguousarray(rc, float), np.ascontiguousarray(rcs, float)
    rs, acc = _forward_pass(B, fac, D, rp, rd_s, z, s, rc, rcs)
    acc += rd_t
    nb.points_forward(-acc, fac.L, fac.V, B.pair_point, B.pair_frame, B.F, Y, rtf)
    dtf = np.ascontiguousarray(fac.S_factor(rtf), float).ravel() if B.F > 0 else np.zeros(0)
    dth = np.empty(B.M)
    nb.points_backward(fac.L, fac.V, B.pair_point, B.pair_frame, B.F, Y, dtf, dth)
    return _backward_pass(B, fac, dth, rs, rp, z, y, s, ys, rc, rcs)


def _forward_pass(C: _Blocks, fac, D, rp, rd_s, z, s, rc, rcs) -> _ForwardPass:
    """forward_observations chunk by chunk: rs (N,) and acc (M,), acc summed over the chunks."""
    acc, rs = np.empty((len(C.chunks) - 1, C.M)), np.empty(C.N)
    each_chunk(C.chunks, lambda c, lo, hi: C.nb.forward_observations(
        C.BasT, C.T13, C.ET, C.pcol, C.fcol, fac.ut, fac.Hss, D, rp, rd_s, z, s, rc, rcs, rs, acc[c], lo, hi))
    return _ForwardPass(rs, _chunk_sum(acc))


def _backward_pass(C: _Blocks, fac, dth, rs, rp, z, y, s, ys, rc, rcs) -> _Direction:
    """backward_observations chunk by chunk: the slack, z, y and y_s parts of the direction from its theta part
    ``dth``, and the step lengths to the boundary (the smallest over the chunks)."""
    N = C.N
    dsl, dzz, dy, dys, out = np.empty(N), np.empty((ROWS, N)), np.empty((ROWS, N)), np.empty(N), \
        np.empty((len(C.chunks) - 1, 2))
    each_chunk(C.chunks, lambda c, lo, hi: C.nb.backward_observations(
        C.BasT, C.T13, C.ET, C.pcol, C.fcol, fac.ut, fac.Hss, dth, rs, rp, z, y, s, ys, rc, rcs, dsl, dzz, dy, dys,
        out[c], lo, hi))
    return _Direction(dth, dsl, dzz, dy, dys, float(out[:, 0].min()), float(out[:, 1].min()))


def _direction_border_kernels(B, fac, D, rp, rd_t, rd_s, z, y, s, ys, rc, rcs, row=None,
                              rc_row=0.0) -> _Direction:
    """_direction_kernels with the border column ``a`` (B.border: a rig model's scale or a Dinkelbach step's
    level) eliminated last (:class:`_BorderedSolver`).

    The structured solve ``u = H0^-1 r0`` runs in the fused passes; ``lambda = (r_l - h'u) / (k - h'v)`` needs
    ``h_s'u_s = h_s'(r_s / Hss) - (Bas' ut h_s / Hss)'u_theta``, so ``h_reduced`` replaces ``h_theta``. Then
    ``x0 = u - lambda v`` goes into the backward pass as ``dtheta0 = u_theta - lambda v_theta``,
    ``r_s - lambda h_s`` (its slack step is then ``u_s - lambda v_s``) and ``rp + lambda a`` (so that
    ``dz = -rp - A dx`` includes the border). A dense row (:class:`_DenseRow`) adds its part to the right-hand
    side, and ``xi q`` (:class:`_BorderedSolver`) is taken from ``dtheta0`` before the backward pass, which
    derives the slack step from it (the row has no slack entries: ``q``'s slack part follows from its theta
    part as any solution's does)."""
    C, nb, inner = B.core, B.nb, fac.fac
    Y, rtf = np.empty((C.P, 3)), np.empty(3 * C.F)
    rc, rcs = np.ascontiguousarray(rc, float), np.ascontiguousarray(rcs, float)
    rs, acc = _forward_pass(C, inner, D, rp, rd_s, z, s, rc, rcs)
    acc += rd_t[:-1]
    r_l = -float(rd_t[-1]) - float(np.sum(B.border * (D * rp - rc / z)))
    if row is not None:
        q = row.q(rc_row)
        acc += row.a[:-1] * q
        r_l -= float(row.a[-1]) * q
    nb.points_forward(-acc, inner.L, inner.V, C.pair_point, C.pair_frame, C.F, Y, rtf)
    dtf = np.ascontiguousarray(inner.S_factor(rtf), float).ravel() if C.F > 0 else np.zeros(0)
    u = np.empty(C.M)
    nb.points_backward(inner.L, inner.V, C.pair_point, C.pair_frame, C.F, Y, dtf, u)
    lam, xi = fac.border_steps(r_l - float(fac.hs @ (rs / inner.Hss)) - float(fac.h_reduced @ u), u)
    dth0 = u - lam * fac.vt
    if xi:
        dth0 -= xi * fac.qt
    rs -= lam * fac.hs
    rp_b = rp + lam * B.border
    d = _backward_pass(C, inner, dth0, rs, rp_b, z, y, s, ys, rc, rcs)
    d = replace(d, theta=np.append(dth0, lam))
    return d if row is None else row.with_steps(d, rc_row)


# ---------------- elementwise steps (numba kernels or numpy) ----------------

# The elementwise kernels get flat views (ravel of a C-ordered array: no copy, the same order), whatever the
# shape of their arguments ((5, N) rows or (N,) slacks): one compiled signature each instead of one per number
# of dimensions, so a process loads 18 kernels from numba's cache instead of 21, and a cold cache compiles 3
# fewer.

def _products_after_step(B: _Blocks, z, y, dz, dy, ap: float, ad: float) -> float:
    """sum (z + ap dz)(y + ad dy)."""
    if B.nb is not None:
        return float(B.nb.products_after_step(z.ravel(), y.ravel(), dz.ravel(), dy.ravel(), ap, ad))
    return float(np.sum((z + ap * dz) * (y + ad * dy)))


def _corrector_target(B: _Blocks, z, y, dz, dy, shift: float) -> np.ndarray:
    """z y + dz dy - shift (Mehrotra's corrector)."""
    if B.nb is not None:
        out = np.empty(z.shape)
        B.nb.corrector_target(z.ravel(), y.ravel(), dz.ravel(), dy.ravel(), shift, out.reshape(-1))
        return out
    return z * y + dz * dy - shift


def _take_step(B: _Blocks, x: np.ndarray, dx: np.ndarray, alpha: float) -> None:
    """x += alpha dx in place."""
    if B.nb is not None and x.flags.c_contiguous and dx.flags.c_contiguous:
        B.nb.step(x.reshape(-1), dx.reshape(-1), alpha)
    else:
        x += alpha * dx


WITNESS_MARGIN = 1e-12  # a primal witness needs every row <= -this * (1 + max|b|) (rounding room)
DUAL_BOUND_MARGIN = 10.0  # a dual bound decides 'optimum > target' when it exceeds target + 10 tol (1 + |bound|)
DUAL_BOUND_DRES = 1e-5  # try the dual bound once the iterate's relative dual residual is below this
DUAL_BOUND_STEPS = 4  # correction solves per dual bound, at most
DUAL_BOUND_GIVE_UP = 1e4  # ... stopped once a correction leaves ||A_theta'y|| above this x the target (measured on
# the OPENCV 45k scene's L-inf levels: every bound that was reached had at most 830 x after its first correction,
# and 32 of 35 failed tries were above 1e4 x after it: 152 correction solves become 56)
DUAL_RESIDUAL_MAX = 1e-3  # the corrected dual point needs ||A_theta' y||_inf <= this * tol


def _witness(B: _Blocks, theta: np.ndarray, target: float, nb: float):
    """The slacks completing ``theta`` to the cheapest primal feasible point, if its objective is <= target.

    ``s_p = max(0, max of its residual rows at s = 0)``; the depth row and the completed rows must hold with
    the margin ``WITNESS_MARGIN (1 + max|b|)``, so that rounding cannot undo the witness. None otherwise.
    """
    rho = B.rows(theta, np.zeros(B.N)) - B.b + WITNESS_MARGIN * nb
    if float(np.max(rho[4])) > 0:
        return None
    s = np.maximum(rho[:4].max(axis=0), 0.0)
    if float(B.w @ s) > target:
        return None
    # exact feasibility of the completed point: the slack enters row k of p with coefficient E[k, p] (-1)
    s = np.where(s > 0, s + WITNESS_MARGIN * nb, 0.0)
    rows = B.rows(theta, s) - B.b
    if float(np.max(rows)) > 0 or float(B.w @ s) > target:
        return None
    return s


def _dual_bound(B: _Blocks, y: np.ndarray, rd_t: np.ndarray, aty_max: float,
                steps: int = DUAL_BOUND_STEPS) -> tuple[float, float]:
    """A dual feasible point near the iterate ``y`` and its objective (a lower bound on the optimum).

    The dual of ``min w.s  s.t.  A [theta; s] <= b, s >= 0`` is ``max -b.y  s.t.  y >= 0, A_theta' y = 0,
    w + A_s' y >= 0``. The iterate has ``A_theta' y = rd_t != 0``. The correction ``dy = Y^2 A u`` with
    ``(A' Y^2 A + diag(0, I)) u = (-r, 0)`` (one more factorization, same block structure) removes
    ``r = A_theta' y`` in the theta rows (``A_theta' Y^2 A u = -r``) and is the smallest change relative to
    ``y`` (``dy_i / y_i = y_i (A u)_i``; measured: the IPM's own scaling ``D = y / z`` instead makes active
    rows move by more than their value, so the corrected point is not >= 0 until the last iterations).
    Repeated with the same factorization (iterative refinement) until ``||A_theta' y||_inf <= aty_max``,
    negative entries clipped to 0 in between; given up once a correction leaves it above
    ``DUAL_BOUND_GIVE_UP * aty_max``. Then scaling by ``alpha = min(1, min_p w_p / (-A_s'y)_p)``
    keeps ``A_theta' y = 0`` and makes ``w + A_s'y >= 0``.
    Returns (bound, ||A_theta' y||_inf of the returned point), or (-inf, residual) when none was found.
    """
    D = y * y
    fac = _normal_solver(B, D, np.ones(B.N))
    yc, r = y, rd_t
    aty = float(np.max(np.abs(r), initial=0.0))
    for _ in range(steps):
        ut, us = fac.solve(-r, np.zeros(B.N))
        yc = np.maximum(yc + D * B.rows(ut, us), 0.0)
        r = B.rows_t(yc)[0]
        aty = float(np.max(np.abs(r), initial=0.0))
        if aty <= aty_max or aty > DUAL_BOUND_GIVE_UP * aty_max:
            break
    if aty > aty_max:
        return -np.inf, aty
    gs = B.rows_t(yc)[1]  # A_s' y (the slack part, <= 0 for the slack LP)
    need = -gs
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(need > B.w, B.w / np.where(need > 0, need, 1.0), 1.0)
    alpha = float(min(1.0, ratio.min(initial=1.0)))
    if alpha <= 0:
        return -np.inf, np.inf
    return -alpha * float(np.sum(B.b * yc)), alpha * aty


@dataclass(frozen=True)
class _IpmOutcome:
    """What :func:`_ipm` returns (internal variable order)."""

    x: np.ndarray | None  # the point (None unless optimal or decided)
    status: SolverStatus
    iterations: int
    message: str
    dual_bound: float | None  # ABOVE_TARGET: the certified lower bound on the optimum, else None


@dataclass
class _Iterate:
    """The primal-dual point; :func:`_take_step` updates its arrays in place."""

    theta: np.ndarray
    s: np.ndarray
    z: np.ndarray
    y: np.ndarray
    ys: np.ndarray


class _DenseRow:
    """The dense last row ``a.theta <= beta`` of an LP with a border column (``B.row``: the depth budget of a
    Dinkelbach step, :func:`colmap_linf.problem.build_dinkelbach_lp`), with its slack ``z`` and multiplier
    ``eta``, which live here rather than in the per-observation arrays of the iterate.

    In the Newton system the row adds ``(eta / z) a a'`` to the theta block, which :class:`_BorderedSolver`
    eliminates together with the border column."""

    def __init__(self, a: np.ndarray, beta: float):
        self.a, self.beta = a, beta
        self.z = self.eta = self.rp = 0.0

    def start(self, theta: np.ndarray, mu: float) -> None:
        """The row's slack at the starting point (kept positive, as Mehrotra's shift does), its multiplier
        centred at ``mu``."""
        self.z = max(self.beta - float(self.a @ theta), 1e-2 * (1.0 + abs(self.beta)))
        self.eta = mu / self.z

    def residuals(self, r: _Residuals, theta: np.ndarray) -> _Residuals:
        """``r`` with the row: its primal residual, ``eta a`` in A'y, ``beta eta`` in b.y, ``z eta``."""
        self.rp = float(self.a @ theta) + self.z - self.beta
        return replace(r, rd_t=r.rd_t + self.eta * self.a, max_rp=max(r.max_rp, abs(self.rp)),
                       by=r.by + self.beta * self.eta, zy=r.zy + self.z * self.eta)

    def q(self, rc: float) -> float:
        """The row's ``(D rp - rc / z)``: its part of the right-hand side is ``a q``."""
        return (self.eta * self.rp - rc) / self.z

    def with_steps(self, d: _Direction, rc: float) -> _Direction:
        """``d`` with the row's dz and deta, and the step lengths that keep them positive."""
        dz = -self.rp - float(self.a @ d.theta)
        de = (-rc - self.eta * dz) / self.z
        ap = min(d.primal_step, -self.z / dz if dz < 0 else 1.0)
        ad = min(d.dual_step, -self.eta / de if de < 0 else 1.0)
        return replace(d, primal_step=ap, dual_step=ad, row_dz=dz, row_deta=de)

    def step(self, d: _Direction, ap: float, ad: float) -> None:
        self.z, self.eta = self.z + ap * d.row_dz, self.eta + ad * d.row_deta


def _starting_point(B: _Blocks, x0: np.ndarray | None) -> _Iterate:
    """Mehrotra's starting point: least-squares x (or ``x0``), minimum-norm dual, both shifted positive."""
    N, M = B.N, B.M
    fac = _normal_solver(B, np.ones((ROWS, N)), np.ones(N))
    if x0 is None:
        gt, gs = B.rows_t(B.b)
        theta, s = fac.solve(gt, gs)
    else:
        theta, s = np.array(x0[:M], float), np.array(x0[M:], float)
    z = B.b - B.rows(theta, s)
    ct = np.zeros(M)
    if B.border_c:
        ct[-1] = -B.border_c
    wt, ws = fac.solve(ct, -B.w)  # the minimum-norm y with A'y = -c
    y = B.rows(wt, ws)
    ys = -ws
    dz = max(-1.5 * min(z.min(), s.min()), 0.0)
    dy = max(-1.5 * min(y.min(), ys.min()), 0.0)
    z, s, y, ys = z + dz, s + dz, y + dy, ys + dy
    zy = float(np.sum(z * y) + s @ ys)
    z, s = z + 0.5 * zy / (y.sum() + ys.sum()), s + 0.5 * zy / (y.sum() + ys.sum())
    y, ys = y + 0.5 * zy / (z.sum() + s.sum()), ys + 0.5 * zy / (z.sum() + s.sum())
    z, s, y, ys = np.maximum(z, 1e-12), np.maximum(s, 1e-12), np.maximum(y, 1e-12), np.maximum(ys, 1e-12)
    return _Iterate(theta, s, z, y, ys)


def _predictor_corrector(B: _Blocks, fac, D, rp, rd_t, rd_s, v: _Iterate, mu: float, m: int,
                         mu_floor: float = 0.0, row: _DenseRow | None = None) -> float:
    """One Mehrotra step on ``v`` (and on ``row``'s slack and multiplier) in place; returns the larger of the
    primal and dual step lengths. The centring target ``sigma mu`` is kept >= ``mu_floor`` (:data:`MU_FLOOR`)."""
    theta, s, z, y, ys = v.theta, v.s, v.z, v.y, v.ys
    state = (B, fac, D, rp, rd_t, rd_s, z, y, s, ys)
    # predictor
    a = _direction(*state, np.multiply(z, y), np.multiply(s, ys), row, 0.0 if row is None else row.z * row.eta)
    ap, ad = a.primal_step, a.dual_step
    mu_aff = _products_after_step(B, z, y, a.z, a.y, ap, ad) + _products_after_step(B, s, ys, a.s, a.ys, ap, ad)
    if row is not None:
        mu_aff += (row.z + ap * a.row_dz) * (row.eta + ad * a.row_deta)
    sigma = min(1.0, (mu_aff / m / mu) ** 3)
    target = max(sigma * mu, mu_floor)
    # corrector
    rc = _corrector_target(B, z, y, a.z, a.y, target)
    rcs = _corrector_target(B, s, ys, a.s, a.ys, target)
    rc_row = 0.0 if row is None else row.z * row.eta + a.row_dz * a.row_deta - target
    del a
    d = _direction(*state, rc, rcs, row, rc_row)
    ap, ad = min(1.0, STEP_FRACTION * d.primal_step), min(1.0, STEP_FRACTION * d.dual_step)

    for x, dx, alpha in ((theta, d.theta, ap), (s, d.s, ap), (z, d.z, ap), (y, d.y, ad), (ys, d.ys, ad)):
        _take_step(B, x, dx, alpha)
    if row is not None:
        row.step(d, ap, ad)
    return max(ap, ad)


ALMOST_FACTOR = 100.0  # a solve to optimality that stops short of the rule returns its best iterate as ALMOST_OPTIMAL
# when that came within this factor of it (max(pres, dres, gap) <= 100 tol) ...
ALMOST_PATIENCE = 10  # ... and stops once no better iterate came for this many iterations (docs/fast_solver.md)
ALMOST_MAX = 1e-6  # ... and never above this, whatever the tolerance (Clarabel's reduced tolerances: 5e-5 .. 1e-4)


class _BestIterate:
    """The iterate of a solve to optimality closest to the stopping rule, once within ALMOST_FACTOR of it.

    Measured on a crop of cup_orbit_video (200 frames, 48,367 observations): the relative dual residual was
    1.6e-8 .. 4.2e-8 (gap 2e-8 .. 1e-8, primal 3e-14) at iterations 76-78, then jumped to 1e-6 .. 4e-4 for the
    remaining 122 iterations, the objective stable to 9 digits; Clarabel then took 38.8 s
    (results/fast_solver/2026-12-18-cup-crop-session9.md)."""

    def __init__(self, tol: float):
        self.tol, self.merit, self.x, self.it = tol, np.inf, None, 0

    def offer(self, v: _Iterate, it: int, pres: float, dres: float, gap: float) -> bool:
        """Keep ``v`` if it is the best so far; True when the solve should stop (no better one for a while)."""
        merit = max(pres, dres, gap) / self.tol
        if merit < self.merit and merit <= ALMOST_FACTOR and merit * self.tol <= ALMOST_MAX:
            self.merit, self.x, self.it = merit, np.concatenate([v.theta, v.s]), it
        return self.x is not None and it - self.it >= ALMOST_PATIENCE

    def outcome(self, out: _IpmOutcome) -> _IpmOutcome:
        """``out`` (a solve that ended without meeting the rule) replaced by the best iterate, if there is one."""
        if self.x is None or out.status not in (SolverStatus.ITERATION_LIMIT, SolverStatus.NUMERICAL_ERROR):
            return out
        return _IpmOutcome(self.x, SolverStatus.ALMOST_OPTIMAL, out.iterations, f"almost optimal: iteration "
                           f"{self.it}, max(pres, dres, gap) {self.merit:.1f} x tol ({out.message})", None)


def _ipm(B: _Blocks, options: SolverOptions, x0, t0: float, best: _BestIterate | None = None) -> _IpmOutcome:
    """Mehrotra predictor-corrector, in the internal variable order (``best``: :class:`_BestIterate`)."""
    tol = float(options.tolerance)
    target = getattr(options, "objective_target", None)
    target = None if target is None else float(target)
    nb = 1.0 + float(np.max(np.abs(B.b)))
    nc = 1.0 + max(float(np.max(np.abs(B.w), initial=0.0)), abs(B.border_c))
    v, row, m = _start(B, x0)  # m: the number of complementarity pairs
    slow = 0
    for it in range(1, int(options.max_iterations) + 1):
        # residuals
        r = _residuals(B, v.theta, v.s, v.z, v.y, v.ys)
        if row is not None:
            r = row.residuals(r, v.theta)
        pobj, dobj = r.pobj, -r.by
        mu, pres = r.zy / m, r.max_rp / nb
        max_rdt = float(np.max(np.abs(r.rd_t), initial=0.0))
        dres = max(max_rdt, r.max_rd_s) / nc
        gap = abs(pobj - dobj) / (1.0 + abs(pobj))
        if not r.finite or not all(np.isfinite([pres, dres, gap, mu])):
            return _IpmOutcome(None, SolverStatus.NUMERICAL_ERROR, it, "non-finite iterate", None)
        logger.debug("fast ipm %3d: pobj %.9g dobj %.9g pres %.1e dres %.1e gap %.1e mu %.1e",
                     it, pobj, dobj, pres, dres, gap, mu)
        if pres <= tol and dres <= tol and gap <= tol:
            return _IpmOutcome(np.concatenate([v.theta, v.s]), SolverStatus.OPTIMAL, it, "solved", None)
        if best is not None and best.offer(v, it, pres, dres, gap):
            return _IpmOutcome(None, SolverStatus.ITERATION_LIMIT, it, "no better iterate for a while", None)
        if _farkas(B, r, max_rdt):
            return _IpmOutcome(None, SolverStatus.INFEASIBLE, it, "primal infeasible (Farkas certificate)", None)
        if target is not None:
            sw = _witness(B, v.theta, target, nb)
            if sw is not None:
                return _IpmOutcome(np.concatenate([v.theta, sw]), SolverStatus.BELOW_TARGET, it, "primal witness",
                                   None)
        if options.time_limit is not None and time.perf_counter() - t0 > options.time_limit:
            return _IpmOutcome(None, SolverStatus.TIME_LIMIT, it, "time limit", None)
        D, Ds = np.divide(v.y, v.z), np.divide(v.ys, v.s)
        fac = None  # free the previous factorization first (peak memory)
        try:
            fac = _normal_solver(B, D, Ds, None if row is None else row.eta / row.z)
        except (np.linalg.LinAlgError, ValueError, RuntimeError) as exc:
            return _IpmOutcome(None, SolverStatus.NUMERICAL_ERROR, it, f"factorization failed: {exc}", None)
        if target is not None and dres <= DUAL_BOUND_DRES \
                and dobj > target + DUAL_BOUND_MARGIN * tol * (1.0 + abs(dobj)):
            bound, aty = _dual_bound(B, v.y, r.rd_t, DUAL_RESIDUAL_MAX * tol)
            logger.debug("fast ipm %3d: dual bound %.9g (||A_theta'y|| %.1e)", it, bound, aty)
            if bound > target + DUAL_BOUND_MARGIN * tol * (1.0 + abs(bound)) :
                return _IpmOutcome(np.concatenate([v.theta, v.s]), SolverStatus.ABOVE_TARGET, it, "dual bound", bound)
        # (a decision is not held to the gap test: its dual bound needs ||A_theta'y|| <= 1e-3 tol, so mu goes on)
        mu_floor = MU_FLOOR * tol * (1.0 + abs(pobj)) / m if target is None else 0.0
        step = _predictor_corrector(B, fac, D, r.rp, r.rd_t, r.rd_s, v, mu, m, mu_floor, row)
        slow = slow + 1 if step < 1e-6 else 0
        if slow >= 5:
            return _IpmOutcome(None, SolverStatus.NUMERICAL_ERROR, it, "stalled (tiny steps)", None)
    last = _primal_feasible(B, v, row, nb, tol) if not getattr(options, "fallback", True) else None
    return _IpmOutcome(last, SolverStatus.ITERATION_LIMIT, int(options.max_iterations), "iteration limit", None)


def _primal_feasible(B: _Blocks, v: _Iterate, row, nb: float, tol: float) -> np.ndarray | None:
    """The iterate's x when it is primal feasible to ``tol`` (for a caller that asked for no fallback: a
    Dinkelbach step next to the optimum, whose primal objective converged where its dual did not), else None."""
    r = _residuals(B, v.theta, v.s, v.z, v.y, v.ys)
    if row is not None:
        r = row.residuals(r, v.theta)
    return np.concatenate([v.theta, v.s]) if r.finite and r.max_rp / nb <= tol else None


def _start(B: _Blocks, x0):
    """(the starting iterate, the dense row with its slack and multiplier or None, the number of
    complementarity pairs)."""
    v = _starting_point(B, x0)
    m = ROWS * B.N + B.N
    if B.row is None:
        return v, None, m
    row = _DenseRow(B.row, B.row_b)
    row.start(v.theta, (float(np.sum(v.z * v.y)) + float(v.s @ v.ys)) / m)
    return v, row, m + 1


def _farkas(B: _Blocks, r: _Residuals, max_rdt: float) -> bool:
    """Whether the iterate's ``y`` certifies primal infeasibility: ``b.y < 0`` and
    ``||A'y - y_s||_inf <= INFEASIBILITY_TOL (-b.y)`` (the border column's objective coefficient taken out of
    the dual residual)."""
    if r.by >= 0:
        return False
    if B.border_c:
        aty = r.rd_t.copy()
        aty[-1] -= B.border_c
        max_rdt = float(np.max(np.abs(aty)))
    return max(max_rdt, r.max_slack_aty) <= INFEASIBILITY_TOL * (-r.by)


@contextlib.contextmanager
def _blas_threads(schur_size: int, assembly_rows: int = 0):
    """One BLAS thread while the frame system is small: threaded OpenBLAS on tiny dense
    factorizations costs more than it gains, and on a busy machine up to 1000x more. All threads when the
    dense assembly of the Schur complement (``assembly_rows`` rows of Vd, 0 if it is not dense) is large:
    at 1M observations (100 frames, 10,000 points) its syrk is 1.35 GFlop per factorization."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        yield
        return
    if schur_size > SINGLE_THREAD_MAX or 0.5 * assembly_rows * schur_size ** 2 > SINGLE_THREAD_FLOPS:
        yield
        return
    with threadpool_limits(limits=1, user_api="blas"):
        yield


class FastIPMBackend(SolverBackend):
    """Structure-exploiting interior point for the slack LP; Clarabel for anything else."""

    name = "fast"
    capabilities = BackendCapabilities(slack_lp_structure=True, objective_target=True, warm_start=True)

    def _import(self):
        import scipy

        return scipy

    def _fallback(self, lp: LinearProgram, options: SolverOptions, reason: str, spent: float) -> SolverResult:
        from .clarabel_backend import ClarabelBackend

        logger.info("fast solver: %s; falling back to Clarabel", reason)
        res = ClarabelBackend().solve(lp, options)
        res.seconds += spent
        res.message = f"fallback from fast ({reason}): {res.message}"
        return res

    def _solve(self, lp: LinearProgram, options: SolverOptions) -> SolverResult:
        t0 = time.perf_counter()
        try:
            B = _extract(lp, _load_kernels())
        except NotRecognised as exc:
            return self._fallback(lp, options, f"LP not recognised: {exc}", time.perf_counter() - t0)
        if (B.border_c or B.row is not None) and getattr(options, "objective_target", None) is not None:
            # the witness and the dual bound assume an objective on the slacks only and rows per observation
            return self._fallback(lp, options, "a decision on an LP with an objective on its border column or a "
                                  "dense row", time.perf_counter() - t0)
        x0 = getattr(options, "initial_x", None)
        if x0 is not None and len(x0) != lp.num_variables:
            x0 = None
        blas = _blas_threads(3 * B.F, 3 * B.P if B.dense_schur else 0)
        best = _BestIterate(float(options.tolerance)) if getattr(options, "objective_target", None) is None else None
        with np.errstate(divide="ignore", invalid="ignore", over="ignore"), blas:
            out = _ipm(B, options, None if x0 is None else B.to_internal(x0), t0, best)
        out = out if best is None else best.outcome(out)
        x, status, iterations, msg, bound = out.x, out.status, out.iterations, out.message, out.dual_bound
        if x is not None:
            x = B.to_lp(x)
        seconds = time.perf_counter() - t0
        if status.decided or status in (SolverStatus.INFEASIBLE, SolverStatus.TIME_LIMIT):
            obj = float(lp.c @ x) if x is not None else float("nan")
            return SolverResult(x, obj, status, self.name, iterations, seconds, msg, dual_bound=bound)
        if getattr(options, "objective_target", None) is not None:
            # a decision was asked for: report "undecided" and let the caller choose (linf moves the level)
            logger.debug("fast solver: no decision after %d iterations (%s)", iterations, msg)
            return SolverResult(None, float("nan"), status, self.name, iterations, seconds, f"undecided ({msg})")
        if not getattr(options, "fallback", True):  # x: the last iterate when it is primal feasible, else None
            logger.debug("fast solver: no convergence after %d iterations (%s); no fallback asked", iterations, msg)
            obj = float(lp.c @ x) if x is not None else float("nan")
            note = "; x: the last iterate, primal feasible" if x is not None else ""
            return SolverResult(x, obj, status, self.name, iterations, seconds, f"not solved ({msg}){note}")
        return self._fallback(lp, options, f"no convergence after {iterations} iterations ({msg})", seconds)
