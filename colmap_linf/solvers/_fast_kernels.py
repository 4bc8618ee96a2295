"""numba kernels for the ``fast`` interior point: the fallback where the compiled kernels were not built.

``colmap_linf/_ckernels.c`` holds the same functions with the same arguments and the same arithmetic in the
same order (compiled at install, loaded without numba's start-up cost); the two give the same bits
(``tests/test_fast_solver.py``), so a change here is made there too. These need ``pip install
colmap-linf[fast]``.

Each kernel is one pass over the observations (or points / (point, frame)
pairs) doing what the numpy path in :mod:`fast_ipm` does with several
vectorized passes over (k, N) arrays: the same arithmetic, summed in a
different order (results agree to rounding). Serial loops (no
``parallel=True``); ``nogil=True`` lets the chunks of one pass run on
separate threads (:mod:`colmap_linf.solvers._chunks`: the per-observation
kernels take an observation range ``lo, hi``, and sums that cross chunks go
to per-chunk buffers, so the bits do not depend on the number of threads),
and solves of separate components overlap.

Layout (observation-first, one observation's data contiguous):

* ``Bas (N, 3, 6)``: the 3 basis rows of an observation on its slots (point
  xyz, frame xyz): residual rows 0 and 2 and the depth row;
* ``T13 (N, 2, 3)``: residual rows 1 and 3 in that basis (rows 0, 2 and the
  depth row are the basis itself, so the five rows are
  ``(b0, T13[0].b, b1, T13[1].b, b2)`` for ``b = Bas g``);
* ``E (N, 4)``: slack coefficients of the four residual rows;
* ``pcol (N,)`` first theta column of the observation's point, ``fcol (N,)``
  of its frame (-1 for the fixed reference frame).

All sizes in the per-observation loops are literal 3 / 5 / 6, so LLVM
unrolls them.
"""

from __future__ import annotations

import numpy as np
from numba import njit

BIG_PIVOT = 1e128  # a pivot that is not clearly positive becomes this (direction dropped)


# ---------------- one observation ----------------

@njit(cache=True, inline="always")
def _gather(theta, pc, fc):
    """The observation's 6 slot values of theta (frame slots 0 for the fixed frame)."""
    g0, g1, g2 = theta[pc], theta[pc + 1], theta[pc + 2]
    if fc >= 0:
        return g0, g1, g2, theta[fc], theta[fc + 1], theta[fc + 2]
    return g0, g1, g2, 0.0, 0.0, 0.0


@njit(cache=True, inline="always")
def _basis_values(Bas, p, g0, g1, g2, g3, g4, g5):
    """b = Bas_p g (3 values)."""
    b0 = Bas[p, 0, 0] * g0 + Bas[p, 0, 1] * g1 + Bas[p, 0, 2] * g2 + Bas[p, 0, 3] * g3 + Bas[p, 0, 4] * g4 \
        + Bas[p, 0, 5] * g5
    b1 = Bas[p, 1, 0] * g0 + Bas[p, 1, 1] * g1 + Bas[p, 1, 2] * g2 + Bas[p, 1, 3] * g3 + Bas[p, 1, 4] * g4 \
        + Bas[p, 1, 5] * g5
    b2 = Bas[p, 2, 0] * g0 + Bas[p, 2, 1] * g1 + Bas[p, 2, 2] * g2 + Bas[p, 2, 3] * g3 + Bas[p, 2, 4] * g4 \
        + Bas[p, 2, 5] * g5
    return b0, b1, b2


@njit(cache=True, inline="always")
def _five_rows(T13, p, b0, b1, b2):
    """The five rows (4 residual, depth) from the basis values."""
    r1 = T13[p, 0, 0] * b0 + T13[p, 0, 1] * b1 + T13[p, 0, 2] * b2
    r3 = T13[p, 1, 0] * b0 + T13[p, 1, 1] * b1 + T13[p, 1, 2] * b2
    return b0, r1, b1, r3, b2


@njit(cache=True, inline="always")
def _basis_dual(T13, p, y0, y1, y2, y3, y4):
    """T' y for the five row values y: the basis coefficients (3 values)."""
    t0 = y0 + T13[p, 0, 0] * y1 + T13[p, 1, 0] * y3
    t1 = y2 + T13[p, 0, 1] * y1 + T13[p, 1, 1] * y3
    t2 = y4 + T13[p, 0, 2] * y1 + T13[p, 1, 2] * y3
    return t0, t1, t2


@njit(cache=True, inline="always")
def _scatter(out, Bas, p, pc, fc, t0, t1, t2, scale):
    """out[slots] += scale * Bas_p' t."""
    for i in range(3):
        out[pc + i] += scale * (Bas[p, 0, i] * t0 + Bas[p, 1, i] * t1 + Bas[p, 2, i] * t2)
    if fc >= 0:
        for i in range(3):
            out[fc + i] += scale * (Bas[p, 0, 3 + i] * t0 + Bas[p, 1, 3 + i] * t1 + Bas[p, 2, 3 + i] * t2)


# ---------------- reading the LP ----------------

@njit(cache=True, nogil=True)
def extract(indptr, indices, data, N, M, pcol, fcol, lo, hi, G, E):
    """Blocks G (hi - lo, 5, 6) and slack coefficients E (hi - lo, 4) of observations lo..hi-1 from the CSR
    rows of A_ub.

    Rows 4p..4p+3 are observation p's residual rows, row 4N+p its depth row. Returns 0, or 1 when a
    row touches a column outside its observation's point / frame slots, 2 when a slack appears
    outside its own observation's residual rows, 3 on a non-finite coefficient.
    """
    G[:] = 0.0
    E[:] = 0.0
    for i in range(hi - lo):
        p = lo + i
        pc, fc = pcol[p], fcol[p]
        for k in range(5):
            r = 4 * p + k if k < 4 else 4 * N + p
            for j in range(indptr[r], indptr[r + 1]):
                c, v = indices[j], data[j]
                if not np.isfinite(v):
                    return 3
                if c >= M:
                    if k == 4 or c - M != p:
                        return 2
                    E[i, k] += v
                elif pc <= c < pc + 3:
                    G[i, k, c - pc] += v
                elif fc >= 0 and fc <= c < fc + 3:
                    G[i, k, 3 + c - fc] += v
                else:
                    return 1
    return 0


@njit(cache=True, nogil=True)
def _basis_one(Gp, Bp, Tp):
    """One observation: Bp (3, 6) = rows (0, 2, 4) of Gp (5, 6), Tp (2, 3) rows 1 and 3 in that basis; False if
    the basis rows do not span (or do not fit) the other two."""
    for a in range(3):
        for i in range(6):
            Bp[a, i] = Gp[2 * a, i]
    g00 = g01 = g02 = g11 = g12 = g22 = 0.0
    for i in range(6):
        b0, b1, b2 = Bp[0, i], Bp[1, i], Bp[2, i]
        g00 += b0 * b0
        g01 += b0 * b1
        g02 += b0 * b2
        g11 += b1 * b1
        g12 += b1 * b2
        g22 += b2 * b2
    scale = g00 + g11 + g22
    if not scale > 0.0:
        return False
    x = g00
    if not x > 1e-15 * scale:
        return False
    l00 = np.sqrt(x)
    l10, l20 = g01 / l00, g02 / l00
    x = g11 - l10 * l10
    if not x > 1e-15 * scale:
        return False
    l11 = np.sqrt(x)
    l21 = (g12 - l20 * l10) / l11
    x = g22 - l20 * l20 - l21 * l21
    if not x > 1e-15 * scale:
        return False
    l22 = np.sqrt(x)
    for m in range(2):
        k = 2 * m + 1
        q0 = q1 = q2 = 0.0
        gmax = 0.0
        for i in range(6):
            gk = Gp[k, i]
            q0 += Bp[0, i] * gk
            q1 += Bp[1, i] * gk
            q2 += Bp[2, i] * gk
            gmax = max(gmax, abs(gk))
        y0 = q0 / l00
        y1 = (q1 - l10 * y0) / l11
        y2 = (q2 - l20 * y0 - l21 * y1) / l22
        x2 = y2 / l22
        x1 = (y1 - l21 * x2) / l11
        x0 = (y0 - l10 * x1 - l20 * x2) / l00
        Tp[m, 0], Tp[m, 1], Tp[m, 2] = x0, x1, x2
        for i in range(6):
            fit = Gp[k, i] - (x0 * Bp[0, i] + x1 * Bp[1, i] + x2 * Bp[2, i])
            if abs(fit) > 1e-12 * (1.0 + gmax):
                return False
    return True


@njit(cache=True, nogil=True)
def basis(G, Bas, T13):
    """Factor each observation's rows as T Bas with Bas = rows (0, 2, 4); False if they do not span."""
    for p in range(G.shape[0]):
        if not _basis_one(G[p], Bas[p], T13[p]):
            return False
    return True


@njit(cache=True, nogil=True)
def slack_basis(rows, sigma, order, l1, lo, hi, Bas, T13):
    """The basis of the slack LP's rows straight from the residual model's rows (``SlackBlocks.block``'s
    arithmetic) for internal observations lo..hi-1: internal i is observation ``order[i]`` of ``rows`` (N, 3, 6)
    and ``sigma`` (N,) (``order`` empty: i itself); ``l1``: the L1 norm's four sign rows. Writes Bas[i], T13[i];
    returns 0, 3 at a non-finite row value, 4 where the basis does not span the other two rows."""
    N = sigma.shape[0]
    if rows.shape[0] != N or (order.shape[0] != 0 and order.shape[0] != N) or Bas.shape[0] != N \
            or T13.shape[0] != N or not 0 <= lo <= hi <= N or rows.shape[1] != 3 or rows.shape[2] != 6 \
            or Bas.shape[1] != 3 or Bas.shape[2] != 6 or T13.shape[1] != 2 or T13.shape[2] != 3:
        raise ValueError("slack_basis(): array sizes do not match")
    G = np.empty((5, 6))
    for i in range(lo, hi):
        p = order[i] if order.shape[0] else i
        if p < 0 or p >= N:
            raise ValueError("slack_basis(): an order entry outside 0..N-1")
        s = sigma[p]
        for j in range(6):
            a1, a2, c = rows[p, 0, j], rows[p, 1, j], rows[p, 2, j]
            sc = s * c
            if l1:
                G[0, j] = a1 + a2 - sc
                G[1, j] = a1 - a2 - sc
                G[2, j] = -a1 + a2 - sc
                G[3, j] = -a1 - a2 - sc
            else:
                G[0, j] = a1 - sc
                G[1, j] = -a1 - sc
                G[2, j] = a2 - sc
                G[3, j] = -a2 - sc
            G[4, j] = -c
        for k in range(5):
            for j in range(6):
                G[k, j] = G[k, j] + 0.0  # -0.0 -> 0.0, as SlackBlocks.block
                if not np.isfinite(G[k, j]):
                    return 3
        if not _basis_one(G, Bas[i], T13[i]):
            return 4
    return 0


# ---------------- products with A ----------------

@njit(cache=True, nogil=True)
def rows(Bas, T13, E, pcol, fcol, theta, s, out, lo, hi):
    """out (5, N) = A x for x = [theta, s], observations lo..hi-1."""
    for p in range(lo, hi):
        g0, g1, g2, g3, g4, g5 = _gather(theta, pcol[p], fcol[p])
        b0, b1, b2 = _basis_values(Bas, p, g0, g1, g2, g3, g4, g5)
        r0, r1, r2, r3, r4 = _five_rows(T13, p, b0, b1, b2)
        sp_ = s[p]
        out[0, p] = r0 + E[p, 0] * sp_
        out[1, p] = r1 + E[p, 1] * sp_
        out[2, p] = r2 + E[p, 2] * sp_
        out[3, p] = r3 + E[p, 3] * sp_
        out[4, p] = r4


@njit(cache=True, nogil=True)
def rows_t(Bas, T13, E, pcol, fcol, y, out_theta, out_s):
    """A' y for y (5, N): theta part into out_theta (M,) (zeroed here), slack part into out_s (N,)."""
    out_theta[:] = 0.0
    for p in range(Bas.shape[0]):
        t0, t1, t2 = _basis_dual(T13, p, y[0, p], y[1, p], y[2, p], y[3, p], y[4, p])
        _scatter(out_theta, Bas, p, pcol[p], fcol[p], t0, t1, t2, 1.0)
        out_s[p] = E[p, 0] * y[0, p] + E[p, 1] * y[1, p] + E[p, 2] * y[2, p] + E[p, 3] * y[3, p]


# ---------------- the normal matrix ----------------

@njit(cache=True, nogil=True)
def assemble(Bas, T13, E, D, Ds, point, frame, pair, Hss, ut, Kpp, Kff, Kpf, lo, hi):
    """Slack elimination and the point / frame / point-frame blocks of A'DA, one pass over observations lo..hi-1.

    Hss (N,), ut (N, 3) the theta-slack coupling in the basis (coupling on the slots: Bas' ut),
    Kpp (P, 3, 3), Kff (F1, 3, 3), Kpf (Q, 3, 3), added to (zeroed by the caller; Kff here, it is the chunk's
    own), accumulated over observations of the same pair.
    """
    Kff[:] = 0.0
    W = np.empty((3, 3))
    K = np.empty((6, 6))
    for p in range(lo, hi):
        d0, d1, d2, d3, d4 = D[0, p], D[1, p], D[2, p], D[3, p], D[4, p]
        e0, e1, e2, e3 = E[p, 0], E[p, 1], E[p, 2], E[p, 3]
        h = Ds[p] + d0 * e0 * e0 + d1 * e1 * e1 + d2 * e2 * e2 + d3 * e3 * e3
        Hss[p] = h
        # ut = T' D E, W = T' D T - ut ut' / h (T rows: e0, T13[0], e1, T13[1], e2)
        ut0, ut1, ut2 = _basis_dual(T13, p, d0 * e0, d1 * e1, d2 * e2, d3 * e3, 0.0)
        a0, a1, a2 = T13[p, 0, 0], T13[p, 0, 1], T13[p, 0, 2]
        c0, c1, c2 = T13[p, 1, 0], T13[p, 1, 1], T13[p, 1, 2]
        W[0, 0] = d0 + d1 * a0 * a0 + d3 * c0 * c0 - ut0 * ut0 / h
        W[1, 1] = d2 + d1 * a1 * a1 + d3 * c1 * c1 - ut1 * ut1 / h
        W[2, 2] = d4 + d1 * a2 * a2 + d3 * c2 * c2 - ut2 * ut2 / h
        W[0, 1] = W[1, 0] = d1 * a0 * a1 + d3 * c0 * c1 - ut0 * ut1 / h
        W[0, 2] = W[2, 0] = d1 * a0 * a2 + d3 * c0 * c2 - ut0 * ut2 / h
        W[1, 2] = W[2, 1] = d1 * a1 * a2 + d3 * c1 * c2 - ut1 * ut2 / h
        ut[p, 0], ut[p, 1], ut[p, 2] = ut0, ut1, ut2
        for i in range(6):
            w0 = W[0, 0] * Bas[p, 0, i] + W[0, 1] * Bas[p, 1, i] + W[0, 2] * Bas[p, 2, i]
            w1 = W[1, 0] * Bas[p, 0, i] + W[1, 1] * Bas[p, 1, i] + W[1, 2] * Bas[p, 2, i]
            w2 = W[2, 0] * Bas[p, 0, i] + W[2, 1] * Bas[p, 1, i] + W[2, 2] * Bas[p, 2, i]
            for j in range(i, 6):
                acc = Bas[p, 0, j] * w0 + Bas[p, 1, j] * w1 + Bas[p, 2, j] * w2
                K[i, j] = acc
                K[j, i] = acc
        pt, fr, q = point[p], frame[p], pair[p]
        for i in range(3):
            for j in range(3):
                Kpp[pt, i, j] += K[i, j]
                Kff[fr, i, j] += K[3 + i, 3 + j]
                Kpf[q, i, j] += K[i, 3 + j]


@njit(cache=True, nogil=True)
def point_factor(Kpp, reg, L):
    """Batched modified 3x3 Cholesky: L (P, 6) = (l00, l10, l11, l20, l21, l22)."""
    for j in range(Kpp.shape[0]):
        k00, k11, k22 = Kpp[j, 0, 0] + reg, Kpp[j, 1, 1] + reg, Kpp[j, 2, 2] + reg
        scale = max(abs(k00) + abs(k11) + abs(k22), 1e-300)
        x = k00
        l00 = np.sqrt(x if x > 1e-15 * scale else BIG_PIVOT)
        l10 = Kpp[j, 1, 0] / l00
        l20 = Kpp[j, 2, 0] / l00
        x = k11 - l10 * l10
        l11 = np.sqrt(x if x > 1e-15 * scale else BIG_PIVOT)
        l21 = (Kpp[j, 2, 1] - l20 * l10) / l11
        x = k22 - l20 * l20 - l21 * l21
        l22 = np.sqrt(x if x > 1e-15 * scale else BIG_PIVOT)
        L[j, 0], L[j, 1], L[j, 2], L[j, 3], L[j, 4], L[j, 5] = l00, l10, l11, l20, l21, l22


@njit(cache=True, nogil=True)
def pair_v(L, Kpf, pair_point, V, lo, hi):
    """V_q = L_j^-1 Kpf_q (Q, 3, 3) for the (point j, frame) pairs q = lo..hi-1."""
    for q in range(lo, hi):
        j = pair_point[q]
        l00, l10, l11, l20, l21, l22 = L[j, 0], L[j, 1], L[j, 2], L[j, 3], L[j, 4], L[j, 5]
        for b in range(3):
            y0 = Kpf[q, 0, b] / l00
            y1 = (Kpf[q, 1, b] - l10 * y0) / l11
            y2 = (Kpf[q, 2, b] - l20 * y0 - l21 * y1) / l22
            V[q, 0, b], V[q, 1, b], V[q, 2, b] = y0, y1, y2


@njit(cache=True, nogil=True)
def schur_dense_pairs(V, pair_frame, pair_start, Kff, F, S, f_lo, f_hi):
    """Block rows f_lo..f_hi-1 of the lower triangle of S (3F, 3F) = Kff - sum_j V_j' V_j, accumulated pair
    by pair (pairs sorted by point; the upper triangle of those rows is zero). Every entry is summed over the
    points in point order, whatever the range, so a split into frame ranges gives the same bits.

    For sparse tracks: cost 27 sum_j q_j^2 / 2 with q_j the frames of point j. A point's pairs are sorted by
    frame (the fixed frames' dummy F last), so the pairs with fb <= fa are those up to qa, and V_qa is read
    once per qa (2026-12-18: the same products summed in the same order, the same bits, in half the time;
    before, the inner loop ran over all of the point's pairs and skipped fb > fa with a branch); the pairs
    beyond the range end the point's loop.
    """
    S[3 * f_lo: 3 * f_hi] = 0.0
    for f in range(f_lo, f_hi):
        for i in range(3):
            for j in range(3):
                S[3 * f + i, 3 * f + j] = Kff[f, i, j]
    for pt in range(pair_start.shape[0] - 1):
        q0, q1 = pair_start[pt], pair_start[pt + 1]
        for qa in range(q0, q1):
            fa = pair_frame[qa]
            if fa < f_lo:
                continue
            if fa >= f_hi:
                break
            a00, a01, a02 = V[qa, 0, 0], V[qa, 0, 1], V[qa, 0, 2]
            a10, a11, a12 = V[qa, 1, 0], V[qa, 1, 1], V[qa, 1, 2]
            a20, a21, a22 = V[qa, 2, 0], V[qa, 2, 1], V[qa, 2, 2]
            ra = 3 * fa
            for qb in range(q0, qa + 1):  # fb = pair_frame[qb] <= fa
                rb = 3 * pair_frame[qb]
                for c in range(3):
                    v0, v1, v2 = V[qb, 0, c], V[qb, 1, c], V[qb, 2, c]
                    S[ra, rb + c] -= a00 * v0 + a10 * v1 + a20 * v2
                    S[ra + 1, rb + c] -= a01 * v0 + a11 * v1 + a21 * v2
                    S[ra + 2, rb + c] -= a02 * v0 + a12 * v1 + a22 * v2


@njit(cache=True, nogil=True)
def dense_v(V, pair_start, pair_frame, F, Vd, p_lo, p_hi):
    """Block rows p_lo..p_hi-1 of Vd (3P, 3F): the free pairs' V blocks of those points (zero elsewhere)."""
    Vd[3 * p_lo: 3 * p_hi] = 0.0
    for j in range(p_lo, p_hi):
        for q in range(pair_start[j], pair_start[j + 1]):
            f = pair_frame[q]
            if f >= F:
                continue
            for a in range(3):
                for b in range(3):
                    Vd[3 * j + a, 3 * f + b] = V[q, a, b]


# ---------------- block solves ----------------

@njit(cache=True, nogil=True)
def points_forward(rt, L, V, pair_point, pair_frame, F, Y, rtf):
    """Forward-substitute the point blocks (L_j^-1 rt_j -> Y) and reduce the frame right-hand side."""
    o = 3 * F
    for j in range(L.shape[0]):
        l00, l10, l11, l20, l21, l22 = L[j, 0], L[j, 1], L[j, 2], L[j, 3], L[j, 4], L[j, 5]
        y0 = rt[o + 3 * j] / l00
        y1 = (rt[o + 3 * j + 1] - l10 * y0) / l11
        y2 = (rt[o + 3 * j + 2] - l20 * y0 - l21 * y1) / l22
        Y[j, 0], Y[j, 1], Y[j, 2] = y0, y1, y2
    rtf[:] = rt[:o]
    for q in range(V.shape[0]):
        f = pair_frame[q]
        if f >= F:
            continue
        j = pair_point[q]
        for b in range(3):
            rtf[3 * f + b] -= V[q, 0, b] * Y[j, 0] + V[q, 1, b] * Y[j, 1] + V[q, 2, b] * Y[j, 2]


@njit(cache=True, nogil=True)
def solve_forward(Bas, ut, Hss, pcol, fcol, L, V, pair_point, pair_frame, r_theta, r_s, F, rt, Y, rtf):
    """First half of the block solve: slack elimination, points forward, frame right-hand side.

    rt (M,) = r_theta - scatter(Bas' ut r_s / Hss); Y (P, 3) = L^-1 rt_points;
    rtf (3F,) = rt_frames - sum_q V_q' Y_point(q).
    """
    rt[:] = r_theta
    for p in range(Hss.shape[0]):
        f = r_s[p] / Hss[p]
        _scatter(rt, Bas, p, pcol[p], fcol[p], ut[p, 0], ut[p, 1], ut[p, 2], -f)
    points_forward(rt, L, V, pair_point, pair_frame, F, Y, rtf)


@njit(cache=True, nogil=True)
def points_backward(L, V, pair_point, pair_frame, F, Y, dtf, dtheta):
    """Frame step dtf into dtheta[:3F], then the point blocks back-substituted (L_j^-T (Y_j - V_j dtf))."""
    o = 3 * F
    P = L.shape[0]
    Z = Y.copy()
    for q in range(V.shape[0]):
        f = pair_frame[q]
        if f >= F:
            continue
        j = pair_point[q]
        for a in range(3):
            Z[j, a] -= V[q, a, 0] * dtf[3 * f] + V[q, a, 1] * dtf[3 * f + 1] + V[q, a, 2] * dtf[3 * f + 2]
    dtheta[:o] = dtf
    for j in range(P):
        l00, l10, l11, l20, l21, l22 = L[j, 0], L[j, 1], L[j, 2], L[j, 3], L[j, 4], L[j, 5]
        x2 = Z[j, 2] / l22
        x1 = (Z[j, 1] - l21 * x2) / l11
        x0 = (Z[j, 0] - l10 * x1 - l20 * x2) / l00
        dtheta[o + 3 * j], dtheta[o + 3 * j + 1], dtheta[o + 3 * j + 2] = x0, x1, x2


@njit(cache=True, nogil=True)
def solve_backward(Bas, ut, Hss, pcol, fcol, L, V, pair_point, pair_frame, Y, dtf, r_s, F, dtheta, ds):
    """Second half: points backward from the frame solution dtf (3F,), then the slacks."""
    points_backward(L, V, pair_point, pair_frame, F, Y, dtf, dtheta)
    for p in range(Hss.shape[0]):
        g0, g1, g2, g3, g4, g5 = _gather(dtheta, pcol[p], fcol[p])
        b0, b1, b2 = _basis_values(Bas, p, g0, g1, g2, g3, g4, g5)
        ds[p] = (r_s[p] - (ut[p, 0] * b0 + ut[p, 1] * b1 + ut[p, 2] * b2)) / Hss[p]


# ---------------- iterates ----------------

@njit(cache=True, nogil=True)
def residuals(Bas, T13, E, pcol, fcol, b, w, theta, s, z, y, ys, rp, gt, rd_s, out, lo, hi):
    """One pass for the residuals of an iterate.

    rp (5, N) = A x + z - b, gt (M,) = theta part of A'y, rd_s (N,) = slack part of A'y + w - ys;
    out = [max|rp|, max|rd_s|, w.s, b.y, z.y + s.ys, max|A'y slack part - ys|, sum rp + sum rd_s] (the last
    one only to detect non-finite values, which max() would skip), over observations lo..hi-1 (gt and out
    are the chunk's own).
    """
    gt[:] = 0.0
    mp = md = pobj = by = zy = mf = chk = 0.0
    for p in range(lo, hi):
        pc, fc = pcol[p], fcol[p]
        g0, g1, g2, g3, g4, g5 = _gather(theta, pc, fc)
        b0, b1, b2 = _basis_values(Bas, p, g0, g1, g2, g3, g4, g5)
        r0, r1, r2, r3, r4 = _five_rows(T13, p, b0, b1, b2)
        sp_ = s[p]
        ax = (r0 + E[p, 0] * sp_, r1 + E[p, 1] * sp_, r2 + E[p, 2] * sp_, r3 + E[p, 3] * sp_, r4)
        for k in range(5):
            v = ax[k] + z[k, p] - b[k, p]
            rp[k, p] = v
            chk += v
            mp = max(mp, abs(v))
            by += b[k, p] * y[k, p]
            zy += z[k, p] * y[k, p]
        t0, t1, t2 = _basis_dual(T13, p, y[0, p], y[1, p], y[2, p], y[3, p], y[4, p])
        _scatter(gt, Bas, p, pc, fc, t0, t1, t2, 1.0)
        gs = E[p, 0] * y[0, p] + E[p, 1] * y[1, p] + E[p, 2] * y[2, p] + E[p, 3] * y[3, p]
        v = gs + w[p] - ys[p]
        rd_s[p] = v
        chk += v
        md = max(md, abs(v))
        mf = max(mf, abs(gs - ys[p]))
        pobj += w[p] * sp_
        zy += sp_ * ys[p]
    out[0], out[1], out[2], out[3], out[4], out[5], out[6] = mp, md, pobj, by, zy, mf, chk


@njit(cache=True, nogil=True)
def forward_observations(Bas, T13, E, pcol, fcol, ut, Hss, D, rp, rd_s, z, s, rc, rcs, rs, acc, lo, hi):
    """Newton direction, first half, over the observations: the slack right-hand side
    rs = -rd_s - E'(D rp - rc/z) - rcs/s, and acc (M,) = A_theta'(D rp - rc/z) + (slack elimination), so
    that the theta right-hand side is -rd_t - acc; observations lo..hi-1 (acc is the chunk's own)."""
    acc[:] = 0.0
    for p in range(lo, hi):
        q0 = D[0, p] * rp[0, p] - rc[0, p] / z[0, p]
        q1 = D[1, p] * rp[1, p] - rc[1, p] / z[1, p]
        q2 = D[2, p] * rp[2, p] - rc[2, p] / z[2, p]
        q3 = D[3, p] * rp[3, p] - rc[3, p] / z[3, p]
        q4 = D[4, p] * rp[4, p] - rc[4, p] / z[4, p]
        qs = E[p, 0] * q0 + E[p, 1] * q1 + E[p, 2] * q2 + E[p, 3] * q3
        v = -rd_s[p] - qs - rcs[p] / s[p]
        rs[p] = v
        f = v / Hss[p]
        t0, t1, t2 = _basis_dual(T13, p, q0, q1, q2, q3, q4)
        _scatter(acc, Bas, p, pcol[p], fcol[p], t0 + f * ut[p, 0], t1 + f * ut[p, 1], t2 + f * ut[p, 2], 1.0)


@njit(cache=True, nogil=True)
def backward_observations(Bas, T13, E, pcol, fcol, ut, Hss, dth, rs, rp, z, y, s, ys, rc, rcs, ds, dz, dy, dys,
                          out, lo, hi):
    """Newton direction, second half, over the observations (after the points and frames): slacks, then
    dz = -rp - A dx, dy = (-rc - y dz) / z, dys = (-rcs - ys ds) / s; out = [primal, dual] step to the
    boundary (capped at 1); observations lo..hi-1 (out is the chunk's own)."""
    ap = 1.0
    ad = 1.0
    for p in range(lo, hi):
        g0, g1, g2, g3, g4, g5 = _gather(dth, pcol[p], fcol[p])
        b0, b1, b2 = _basis_values(Bas, p, g0, g1, g2, g3, g4, g5)
        dsp = (rs[p] - (ut[p, 0] * b0 + ut[p, 1] * b1 + ut[p, 2] * b2)) / Hss[p]
        ds[p] = dsp
        r0, r1, r2, r3, r4 = _five_rows(T13, p, b0, b1, b2)
        ax = (r0 + E[p, 0] * dsp, r1 + E[p, 1] * dsp, r2 + E[p, 2] * dsp, r3 + E[p, 3] * dsp, r4)
        for k in range(5):
            dzk = -rp[k, p] - ax[k]
            dyk = (-rc[k, p] - y[k, p] * dzk) / z[k, p]
            dz[k, p] = dzk
            dy[k, p] = dyk
            ap = min(ap, -z[k, p] / _negative(dzk))
            ad = min(ad, -y[k, p] / _negative(dyk))
        dysp = (-rcs[p] - ys[p] * dsp) / s[p]
        dys[p] = dysp
        ap = min(ap, -s[p] / _negative(dsp))
        ad = min(ad, -ys[p] / _negative(dysp))
    out[0], out[1] = ap, ad


@njit(cache=True, inline="always")
def _negative(d):
    """min(d, -1e-300): the ratio -v / this is -v / d where d <= -1e-300 (the same bits), else >= 1 for
    v >= 1e-300 (interior iterates; no limit, the step is capped at 1). Without a branch: the data-dependent
    'if d < 0' it replaces was mispredicted about half the time (the step ratios alone, 5 x 1M entries, one
    thread: 53 ms with the branch, 15 ms without)."""
    return min(d, -1e-300)


# ---------------- elementwise steps of an iteration ----------------

@njit(cache=True, nogil=True)
def products_after_step(z, y, dz, dy, ap, ad):
    """sum (z + ap dz)(y + ad dy) over all entries (z, y of any shape, flattened)."""
    zf, yf, dzf, dyf = z.ravel(), y.ravel(), dz.ravel(), dy.ravel()
    acc = 0.0
    for i in range(zf.shape[0]):
        acc += (zf[i] + ap * dzf[i]) * (yf[i] + ad * dyf[i])
    return acc


@njit(cache=True, nogil=True)
def corrector_target(z, y, dz, dy, shift, out):
    """out = z y + dz dy - shift (Mehrotra's second-order complementarity right-hand side)."""
    zf, yf, dzf, dyf, of = z.ravel(), y.ravel(), dz.ravel(), dy.ravel(), out.ravel()
    for i in range(zf.shape[0]):
        of[i] = zf[i] * yf[i] + dzf[i] * dyf[i] - shift


@njit(cache=True, nogil=True)
def step(x, dx, a):
    """x += a dx in place (any shape)."""
    xf, df = x.ravel(), dx.ravel()
    for i in range(xf.shape[0]):
        xf[i] += a * df[i]
