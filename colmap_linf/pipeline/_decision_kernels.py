"""numba kernel of the decision stage: the fallback where the compiled kernels were not built (the same
function, the same bits, is ``triangulation_sums`` of ``colmap_linf/_ckernels.c``; ``pip install
colmap-linf[fast]``).

:func:`triangulation_sums` is one pass over the observations doing what
:func:`colmap_linf.pipeline.decision._normal_equations` does in vectorized
numpy for :func:`~colmap_linf.pipeline.decision.triangulate`: the same
operations in the same order (the camera-frame point summed coordinate by
coordinate, each weighted product accumulated per point in observation
order, as ``np.bincount`` does), so both give the same bits
(``tests/test_decision.py``). Serial: the sums per point follow the
observation order.
"""

from __future__ import annotations

from numba import njit


@njit(cache=True, nogil=True)
def triangulation_sums(R, X, t, obs_point, uv, s, w, H6, g):
    """The weighted Gauss-Newton sums of the pixel residuals with the cameras fixed, per point.

    ``R`` (N, 3, 3) rotations, ``X`` (P, 3) points, ``t`` (N, 3) camera translations, ``uv`` (N, 2)
    normalized observations, ``s`` (N,) normalized units per pixel, ``w`` (N,) weights; writes ``H6`` (P, 6),
    the upper triangle (00, 01, 02, 11, 12, 22) of sum w J'J, and ``g`` (P, 3), sum w J'r. An observation
    behind its camera (depth <= 0) gets weight 0.
    """
    H6[:] = 0.0
    g[:] = 0.0
    for n in range(len(obs_point)):
        p = obs_point[n]
        x0, x1, x2 = X[p, 0], X[p, 1], X[p, 2]
        c0 = R[n, 0, 0] * x0 + R[n, 0, 1] * x1 + R[n, 0, 2] * x2 + t[n, 0]
        c1 = R[n, 1, 0] * x0 + R[n, 1, 1] * x1 + R[n, 1, 2] * x2 + t[n, 1]
        z = R[n, 2, 0] * x0 + R[n, 2, 1] * x1 + R[n, 2, 2] * x2 + t[n, 2]
        wk, zs = (w[n], z) if z > 0 else (0.0, 1.0)
        u, v = c0 / zs, c1 / zs
        r0, r1 = (uv[n, 0] - u) / s[n], (uv[n, 1] - v) / s[n]
        d = zs * s[n]
        j00, j01 = (R[n, 0, 0] - u * R[n, 2, 0]) / d, (R[n, 1, 0] - v * R[n, 2, 0]) / d
        j10, j11 = (R[n, 0, 1] - u * R[n, 2, 1]) / d, (R[n, 1, 1] - v * R[n, 2, 1]) / d
        j20, j21 = (R[n, 0, 2] - u * R[n, 2, 2]) / d, (R[n, 1, 2] - v * R[n, 2, 2]) / d
        H6[p, 0] += (j00 * j00 + j01 * j01) * wk
        H6[p, 1] += (j00 * j10 + j01 * j11) * wk
        H6[p, 2] += (j00 * j20 + j01 * j21) * wk
        H6[p, 3] += (j10 * j10 + j11 * j11) * wk
        H6[p, 4] += (j10 * j20 + j11 * j21) * wk
        H6[p, 5] += (j20 * j20 + j21 * j21) * wk
        g[p, 0] += (j00 * r0 + j01 * r1) * wk
        g[p, 1] += (j10 * r0 + j11 * r1) * wk
        g[p, 2] += (j20 * r0 + j21 * r1) * wk
