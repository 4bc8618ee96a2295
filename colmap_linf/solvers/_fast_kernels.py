"""numba kernels for the ``fast`` interior point (optional: ``pip install colmap-linf[fast]``).

Each kernel is one pass over the observations (or points / (point, frame)
pairs) doing what the numpy path in :mod:`fast_ipm` does with several
vectorized passes over (k, N) arrays: the same arithmetic, summed in a
different order (results agree to rounding). Arrays are observation-first
(``BasT (N, r, 6)``, ``TT (N, 5, r)``) so one observation's data is
contiguous; serial loops (no ``parallel=True``): deterministic sums, and the
machine's cores are shared.
"""

from __future__ import annotations

import numpy as np
from numba import njit

BIG_PIVOT = 1e128  # a pivot that is not clearly positive becomes this (direction dropped)


@njit(cache=True, fastmath=False)
def rows(BasT, TT, ET, idx6, theta, s, out):
    """out (5, N) = A x for x = [theta, s]; idx6 (6, N) columns, M = padding (zero)."""
    N, r = BasT.shape[0], BasT.shape[1]
    M = theta.shape[0]
    g = np.empty(6)
    bv = np.empty(r)
    for p in range(N):
        for i in range(6):
            c = idx6[i, p]
            g[i] = theta[c] if c < M else 0.0
        for a in range(r):
            acc = 0.0
            for i in range(6):
                acc += BasT[p, a, i] * g[i]
            bv[a] = acc
        for k in range(5):
            acc = 0.0
            for a in range(r):
                acc += TT[p, k, a] * bv[a]
            if k < 4:
                acc += ET[p, k] * s[p]
            out[k, p] = acc


@njit(cache=True, fastmath=False)
def rows_t(BasT, TT, ET, idx6, y, M, out_theta, out_s):
    """A' y for y (5, N): theta part into out_theta (M,) (zeroed here), slack part into out_s (N,)."""
    N, r = BasT.shape[0], BasT.shape[1]
    out_theta[:] = 0.0
    ty = np.empty(r)
    for p in range(N):
        for a in range(r):
            acc = 0.0
            for k in range(5):
                acc += TT[p, k, a] * y[k, p]
            ty[a] = acc
        for i in range(6):
            c = idx6[i, p]
            if c < M:
                acc = 0.0
                for a in range(r):
                    acc += BasT[p, a, i] * ty[a]
                out_theta[c] += acc
        acc = 0.0
        for k in range(4):
            acc += ET[p, k] * y[k, p]
        out_s[p] = acc


@njit(cache=True, fastmath=False)
def assemble(BasT, TT, ET, D, Ds, point, frame, pair, P, F1, Q, Hss, u, Kpp, Kff, Kpf):
    """Slack elimination and the point / frame / point-frame blocks of A'DA, one pass.

    Hss (N,), u (N, 6) the theta-slack coupling, Kpp (P, 3, 3), Kff (F1, 3, 3),
    Kpf (Q, 3, 3) (accumulated over observations of the same pair).
    """
    N, r = BasT.shape[0], BasT.shape[1]
    Kpp[:] = 0.0
    Kff[:] = 0.0
    Kpf[:] = 0.0
    ut = np.empty(r)
    W = np.empty((r, r))
    WB = np.empty((r, 6))
    K = np.empty((6, 6))
    for p in range(N):
        h = Ds[p]
        for k in range(4):
            h += D[k, p] * ET[p, k] * ET[p, k]
        Hss[p] = h
        for a in range(r):
            acc = 0.0
            for k in range(4):
                acc += TT[p, k, a] * D[k, p] * ET[p, k]
            ut[a] = acc
        for a in range(r):
            for c in range(a, r):
                acc = 0.0
                for k in range(5):
                    acc += TT[p, k, a] * D[k, p] * TT[p, k, c]
                acc -= ut[a] * ut[c] / h
                W[a, c] = acc
                W[c, a] = acc
        for i in range(6):
            acc = 0.0
            for a in range(r):
                acc += BasT[p, a, i] * ut[a]
            u[p, i] = acc
        for a in range(r):
            for j in range(6):
                acc = 0.0
                for c in range(r):
                    acc += W[a, c] * BasT[p, c, j]
                WB[a, j] = acc
        for i in range(6):
            for j in range(i, 6):
                acc = 0.0
                for a in range(r):
                    acc += BasT[p, a, i] * WB[a, j]
                K[i, j] = acc
                K[j, i] = acc
        pt, fr, q = point[p], frame[p], pair[p]
        for i in range(3):
            for j in range(3):
                Kpp[pt, i, j] += K[i, j]
                Kff[fr, i, j] += K[3 + i, 3 + j]
                Kpf[q, i, j] += K[i, 3 + j]


@njit(cache=True, fastmath=False)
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


@njit(cache=True, fastmath=False)
def pair_v(L, Kpf, pair_point, V):
    """V_q = L_j^-1 Kpf_q (Q, 3, 3) for every (point j, frame) pair q."""
    for q in range(Kpf.shape[0]):
        j = pair_point[q]
        l00, l10, l11, l20, l21, l22 = L[j, 0], L[j, 1], L[j, 2], L[j, 3], L[j, 4], L[j, 5]
        for b in range(3):
            y0 = Kpf[q, 0, b] / l00
            y1 = (Kpf[q, 1, b] - l10 * y0) / l11
            y2 = (Kpf[q, 2, b] - l20 * y0 - l21 * y1) / l22
            V[q, 0, b], V[q, 1, b], V[q, 2, b] = y0, y1, y2


@njit(cache=True, fastmath=False)
def schur_dense_pairs(V, pair_frame, pair_start, Kff, F, S):
    """S (3F, 3F) = Kff - sum_j V_j' V_j, accumulated pair by pair (pairs sorted by point).

    For sparse tracks: cost 27 sum_j q_j^2 with q_j the frames of point j.
    """
    S[:] = 0.0
    for f in range(F):
        for i in range(3):
            for j in range(3):
                S[3 * f + i, 3 * f + j] = Kff[f, i, j]
    for pt in range(pair_start.shape[0] - 1):
        q0, q1 = pair_start[pt], pair_start[pt + 1]
        for qa in range(q0, q1):
            fa = pair_frame[qa]
            if fa >= F:
                continue
            for qb in range(qa, q1):
                fb = pair_frame[qb]
                if fb >= F:
                    continue
                for b in range(3):
                    for c in range(3):
                        acc = V[qa, 0, b] * V[qb, 0, c] + V[qa, 1, b] * V[qb, 1, c] + V[qa, 2, b] * V[qb, 2, c]
                        S[3 * fa + b, 3 * fb + c] -= acc
                        if qb != qa:
                            S[3 * fb + c, 3 * fa + b] -= acc


@njit(cache=True, fastmath=False)
def dense_v(V, pair_point, pair_frame, F, Vd):
    """Vd (3P, 3F) with the free pairs' V blocks (zero elsewhere)."""
    Vd[:] = 0.0
    for q in range(V.shape[0]):
        f = pair_frame[q]
        if f >= F:
            continue
        j = pair_point[q]
        for a in range(3):
            for b in range(3):
                Vd[3 * j + a, 3 * f + b] = V[q, a, b]


@njit(cache=True, fastmath=False)
def _points_forward_frame_rhs(rt, L, V, pair_point, pair_frame, F, Y, rtf):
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


@njit(cache=True, fastmath=False)
def solve_forward(u, Hss, idx6, L, V, pair_point, pair_frame, r_theta, r_s, F, rt, Y, rtf):
    """First half of the block solve: slack elimination, points forward, frame right-hand side.

    rt (M,) = r_theta - scatter(u r_s / Hss); Y (P, 3) = L^-1 rt_points;
    rtf (3F,) = rt_frames - sum_q V_q' Y_point(q).
    """
    N = Hss.shape[0]
    M = r_theta.shape[0]
    rt[:] = r_theta
    for p in range(N):
        f = r_s[p] / Hss[p]
        for i in range(6):
            c = idx6[i, p]
            if c < M:
                rt[c] -= u[p, i] * f
    _points_forward_frame_rhs(rt, L, V, pair_point, pair_frame, F, Y, rtf)


@njit(cache=True, fastmath=False)
def _points_backward(L, V, pair_point, pair_frame, F, Y, dtf, dtheta):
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


@njit(cache=True, fastmath=False)
def solve_backward(u, Hss, idx6, L, V, pair_point, pair_frame, Y, dtf, r_s, F, dtheta, ds):
    """Second half: points backward from the frame solution dtf (3F,), then the slacks."""
    N = Hss.shape[0]
    M = dtheta.shape[0]
    _points_backward(L, V, pair_point, pair_frame, F, Y, dtf, dtheta)
    for p in range(N):
        acc = 0.0
        for i in range(6):
            c = idx6[i, p]
            if c < M:
                acc += u[p, i] * dtheta[c]
        ds[p] = (r_s[p] - acc) / Hss[p]


@njit(cache=True, fastmath=False)
def residuals(BasT, TT, ET, idx6, b, w, theta, s, z, y, ys, rp, gt, rd_s, out):
    """One pass for the residuals of an iterate.

    rp (5, N) = A x + z - b, gt (M,) = theta part of A'y, rd_s (N,) = slack part of A'y + w - ys;
    out = [max|rp|, max|rd_s|, w.s, b.y, z.y + s.ys, max|A'y slack part - ys|, sum rp + sum rd_s] (the last
    one only to detect non-finite values, which max() would skip).
    """
    N, r = BasT.shape[0], BasT.shape[1]
    M = theta.shape[0]
    gt[:] = 0.0
    g = np.empty(6)
    bv = np.empty(r)
    ty = np.empty(r)
    mp = 0.0
    md = 0.0
    pobj = 0.0
    by = 0.0
    zy = 0.0
    mf = 0.0
    chk = 0.0
    for p in range(N):
        for i in range(6):
            c = idx6[i, p]
            g[i] = theta[c] if c < M else 0.0
        for a in range(r):
            acc = 0.0
            for i in range(6):
                acc += BasT[p, a, i] * g[i]
            bv[a] = acc
            acc = 0.0
            for k in range(5):
                acc += TT[p, k, a] * y[k, p]
            ty[a] = acc
        gs = 0.0
        for k in range(5):
            acc = 0.0
            for a in range(r):
                acc += TT[p, k, a] * bv[a]
            if k < 4:
                acc += ET[p, k] * s[p]
                gs += ET[p, k] * y[k, p]
            v = acc + z[k, p] - b[k, p]
            rp[k, p] = v
            chk += v
            mp = max(mp, abs(v))
            by += b[k, p] * y[k, p]
            zy += z[k, p] * y[k, p]
        for i in range(6):
            c = idx6[i, p]
            if c < M:
                acc = 0.0
                for a in range(r):
                    acc += BasT[p, a, i] * ty[a]
                gt[c] += acc
        v = gs + w[p] - ys[p]
        rd_s[p] = v
        chk += v
        md = max(md, abs(v))
        mf = max(mf, abs(gs - ys[p]))
        pobj += w[p] * s[p]
        zy += s[p] * ys[p]
    out[0], out[1], out[2], out[3], out[4], out[5], out[6] = mp, md, pobj, by, zy, mf, chk


@njit(cache=True, fastmath=False)
def direction_forward(BasT, TT, ET, idx6, u, Hss, L, V, pair_point, pair_frame, F, D, rp, rd_t, rd_s, z, s, rc,
                      rcs, rs, Y, rtf):
    """Newton direction, first half: the right-hand side -rd - A'(D rp - rc/z) - [0; rcs/s] with the
    slacks eliminated (rs (N,) keeps the slack right-hand side), points forward (Y (P, 3)), and the frame
    right-hand side rtf (3F,)."""
    N, r = BasT.shape[0], BasT.shape[1]
    M = rd_t.shape[0]
    rt = -rd_t
    ty = np.empty(r)
    q = np.empty(5)
    for p in range(N):
        for k in range(5):
            q[k] = D[k, p] * rp[k, p] - rc[k, p] / z[k, p]
        qs = 0.0
        for k in range(4):
            qs += ET[p, k] * q[k]
        for a in range(r):
            acc = 0.0
            for k in range(5):
                acc += TT[p, k, a] * q[k]
            ty[a] = acc
        v = -rd_s[p] - qs - rcs[p] / s[p]
        rs[p] = v
        f = v / Hss[p]
        for i in range(6):
            c = idx6[i, p]
            if c < M:
                acc = 0.0
                for a in range(r):
                    acc += BasT[p, a, i] * ty[a]
                rt[c] -= acc + u[p, i] * f
    _points_forward_frame_rhs(rt, L, V, pair_point, pair_frame, F, Y, rtf)


@njit(cache=True, fastmath=False)
def direction_backward(BasT, TT, ET, idx6, u, Hss, L, V, pair_point, pair_frame, F, Y, dtf, rs, rp, z, y, s, ys,
                       rc, rcs, dth, ds, dz, dy, dys, out):
    """Newton direction, second half: points backward from the frame step dtf, slacks, then
    dz = -rp - A dx, dy = (-rc - y dz) / z, dys = (-rcs - ys ds) / s; out = [primal, dual] step to
    the boundary (capped at 1)."""
    N, r = BasT.shape[0], BasT.shape[1]
    M = dth.shape[0]
    _points_backward(L, V, pair_point, pair_frame, F, Y, dtf, dth)
    g = np.empty(6)
    bv = np.empty(r)
    ap = 1.0
    ad = 1.0
    for p in range(N):
        acc = 0.0
        for i in range(6):
            c = idx6[i, p]
            g[i] = dth[c] if c < M else 0.0
            acc += u[p, i] * g[i]
        dsp = (rs[p] - acc) / Hss[p]
        ds[p] = dsp
        for a in range(r):
            acc = 0.0
            for i in range(6):
                acc += BasT[p, a, i] * g[i]
            bv[a] = acc
        for k in range(5):
            acc = 0.0
            for a in range(r):
                acc += TT[p, k, a] * bv[a]
            if k < 4:
                acc += ET[p, k] * dsp
            dzk = -rp[k, p] - acc
            dyk = (-rc[k, p] - y[k, p] * dzk) / z[k, p]
            dz[k, p] = dzk
            dy[k, p] = dyk
            if dzk < 0.0:
                ap = min(ap, -z[k, p] / dzk)
            if dyk < 0.0:
                ad = min(ad, -y[k, p] / dyk)
        dysp = (-rcs[p] - ys[p] * dsp) / s[p]
        dys[p] = dysp
        if dsp < 0.0:
            ap = min(ap, -s[p] / dsp)
        if dysp < 0.0:
            ad = min(ad, -ys[p] / dysp)
    out[0], out[1] = ap, ad
