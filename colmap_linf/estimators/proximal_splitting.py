"""``prox``: L-inf minimisation by proximal splitting (Eriksson & Isaksson [1]_, Algorithm 1); ``sh-prox``.

The problem is ``min_x ||e(x)||_{p,inf} = max_i ||e_i(x)||_p`` with ``e_i`` the
reprojection error of observation i in pixels (the residual model's
normalized residual divided by the local pixel scale), p in {1, 2, inf}
(``inf`` is the per-observation norm of the project's LP estimators).
Algorithm 1 splits it with an auxiliary ``T ~ e(x)`` and a scaled multiplier
``b``; one iteration is::

    x   <- a few BA iterations on the moved measurements  u_hat = u + T - b   (28), (32)
    T   <- prox of (1/rho) ||.||_{p,inf}  at  b + e(x)                          (29), (33)-(38)
    b   <- b + e(x) - T                                                         (30)
    rho <- eta rho                                                              (39)

until ``||rho J^T (T_k - T_{k-1})||_2 < eps`` and ``||b_k - b_{k-1}||_2 < eps``
(44)-(45), or ``max_iterations``. With rho growing geometrically, (44) stays
O(10) in our units on the synthetic scenes (rho and 1/|T_k - T_{k-1}| grow
together), so a second rule ends the run: (45) holds and the best max error
improved by less than ``stall_tol`` (relative) over ``stall_window``
iterations; ``ProxResult.stop`` says which rule fired. Initialisation (section 4.1): ``x0`` = the
input model, ``T0 = e(x0)``, ``b0 = 0``.

The x-step is pycolmap bundle adjustment with rotations and intrinsics held
constant, on a working copy whose 2D points are the moved measurements in
pixels (``colmap_io.bundle_adjustment.MovedMeasurementBA``; needs the reconstruction, so
the caller passes it in :class:`EstimateContext`), or a Gauss-Newton step
with a Schur complement on the points in the residual-model space
(``x_step="numpy"``: the same known-rotation least squares, normalized
residuals weighted by the pixel scale; no pycolmap, used by the tests and
when no reconstruction is at hand).

The T-step is exact: by Moreau's decomposition the prox of ``lam ||.||_{p,inf}``
clips every row into the p-ball of radius ``theta*``, the root of the
decreasing piecewise-linear dual function
``g(theta) = sum_i ||a_i - P_{B_p(theta)}(a_i)||_q - lam`` (q the dual
exponent), found by Newton's method from ``theta = 0`` (finite convergence
on a convex piecewise-linear function).

Units: ``e``, ``T``, ``b`` and ``eps`` are pixels, so ``rho`` is in 1/pixel;
the paper's ``rho0 = 1e-3`` is 1e-3 /px, i.e. ``1e-3 * f`` in normalized units
(about 1.2 for f = 1200 px). The estimate returned is the iterate with the
smallest max error seen (every iterate is a valid upper bound).

Outliers: plain L-inf has no outlier notion; ``prox`` marks none by default
(``mark_above_sigma=True`` marks the observations above sigma at the end).
``sh-prox`` wraps it in the Sim-Hartley removal loop [2]_.

References
----------
.. [1] A. Eriksson and M. Isaksson, "Pseudoconvex proximal splitting for L-infinity problems in multiview
   geometry", IEEE Conference on Computer Vision and Pattern Recognition (CVPR), 2014.
.. [2] K. Sim and R. Hartley, "Removing outliers using the L-infinity norm", IEEE Conference on Computer
   Vision and Pattern Recognition (CVPR), pp. I: 485-494, 2006.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import scipy.sparse as sp

from ..errors import InputError
from ..log import logger
from ..problem import ResidualModel
from ..problem.residuals import input_theta
from .base import EstimateContext, EstimateResult
from .options import ProxOptions, ShProxOptions

__all__ = ["GaussNewtonXStep", "ProxOptions", "ProxResult", "ShProxOptions", "ShProxResult", "estimate_prox",
           "estimate_sh_prox", "input_theta", "prox_linf", "prox_mixed_norm", "prox_sh"]


@dataclass
class ProxResult:
    """Output of :func:`prox_linf`."""

    theta: np.ndarray  # the best iterate
    max_error: float  # its max_i ||e_i||_p, pixels
    iterations: int
    converged: bool  # stopped on (44)-(45) or on the stall rule, not on max_iterations
    stop: str = ""  # "(44)-(45)", "stall" or "max_iterations"
    history: list = field(default_factory=list)  # (iteration, max error, ||(44)||, ||(45)||, rho) every 10th
    seconds: float = 0.0
    x_step_seconds: float = 0.0


# ----------------------------------------------------------------------------
# the T-step: prox of the mixed (p, inf) norm
def _dual_norm_part(a: np.ndarray, theta: float, p: str) -> tuple[np.ndarray, np.ndarray]:
    """Per row: h_i(theta) = ||a_i - P_{B_p(theta)}(a_i)||_q and its slope in theta."""
    if p == "inf":  # q = 1: the excess over the box, summed
        ex = np.abs(a) - theta
        return np.maximum(ex, 0).sum(axis=1), -(ex > 0).sum(axis=1).astype(float)
    if p == "2":  # q = 2: block soft threshold
        ex = np.linalg.norm(a, axis=1) - theta
        return np.maximum(ex, 0), -(ex > 0).astype(float)
    if p == "1":  # q = inf: 2-D projection on the L1 ball, residual = min(|a_j|, tau) with tau below
        m = np.sort(np.abs(a), axis=1)[:, ::-1]
        one = m[:, 0] - theta
        two = 0.5 * (m[:, 0] + m[:, 1] - theta)
        h = np.maximum(np.maximum(one, two), 0.0)
        slope = np.where(h <= 0, 0.0, np.where(one >= two, -1.0, -0.5))
        return h, slope
    raise ValueError(f"p must be '1', '2' or 'inf', not {p!r}")


def project_rows(a: np.ndarray, theta: float, p: str) -> np.ndarray:
    """Every row of ``a`` projected on the p-ball of radius ``theta``."""
    if p == "inf":
        return np.clip(a, -theta, theta)
    if p == "2":
        n = np.linalg.norm(a, axis=1, keepdims=True)
        return a * np.minimum(1.0, theta / np.maximum(n, 1e-300))
    tau, _ = _dual_norm_part(a, theta, "1")
    return a - np.sign(a) * np.minimum(np.abs(a), tau[:, None])


def row_norms(a: np.ndarray, p: str) -> np.ndarray:
    return {"inf": lambda: np.abs(a).max(axis=1), "2": lambda: np.linalg.norm(a, axis=1),
            "1": lambda: np.abs(a).sum(axis=1)}[p]()


def prox_mixed_norm(a: np.ndarray, lam: float, p: str = "inf") -> tuple[np.ndarray, float]:
    """argmin_X lam ||X||_{p,inf} + 1/2 ||X - a||_F^2, and the clip radius theta*.

    Moreau: X = a - Z with Z the projection of ``a`` on the (q, 1) ball of
    radius lam; Z rows are the prox of theta ||.||_q, so X rows are the
    p-ball projections of radius theta*, where sum_i h_i(theta*) = lam.
    """
    h0, _ = _dual_norm_part(a, 0.0, p)
    if h0.sum() <= lam:  # a lies in the dual ball: the prox is zero
        return np.zeros_like(a), 0.0
    theta, top = 0.0, float(row_norms(a, p).max())
    for _ in range(200):  # Newton from the left on a convex decreasing piecewise-linear g
        h, slope = _dual_norm_part(a, theta, p)
        g, dg = h.sum() - lam, slope.sum()
        if g <= 1e-12 * lam or dg >= 0:
            break
        new = min(theta - g / dg, top)
        if new <= theta:
            break
        theta = new
    return project_rows(a, theta, p), theta


# ----------------------------------------------------------------------------
# errors and Jacobians in pixels on the residual model
def pixel_errors(model: ResidualModel, theta: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(N, 2) e(x) = projection - measurement, in pixels (= -residual / scale)."""
    return -model.residuals(theta) / scale[:, None]


def error_jacobian(model: ResidualModel, theta: np.ndarray, scale: np.ndarray) -> sp.csr_matrix:
    """(2N x M) Jacobian of e(theta) flattened observation-major."""
    N = model.num_observations
    D = model.depths(theta)
    r = (model.numerators(theta) / D[:, None]).ravel()
    C_rep = model.C[np.repeat(np.arange(N), 2)]
    w = -1.0 / (np.repeat(scale * D, 2))
    return sp.diags(w) @ (model.A - sp.diags(r) @ C_rep)


class GaussNewtonXStep:
    """x-step without pycolmap: Levenberg-Marquardt on ``sum ||e(theta) - target||^2``.

    The normal equations are reduced to the frame translations with the
    3 x 3 point blocks (Schur complement), as a BA solver does. The damping
    is kept across calls; a step is accepted if it lowers the cost and keeps
    every depth positive.
    """

    def __init__(self, model: ResidualModel, scale: np.ndarray, iterations: int = 1, min_depth: float = 1e-9):
        self.model, self.scale, self.iterations, self.min_depth = model, scale, iterations, min_depth
        M = model.num_variables
        self.pcols = (np.asarray(model.layout.point_column)[:, None] + np.arange(3)).ravel()
        # the dense block: every column that is not a point coordinate (the free translations and, on a
        # rig, the scale column lambda of the sensor offsets, which comes after the points)
        self.tcols = np.setdiff1d(np.arange(M), self.pcols)
        self.order = np.concatenate([self.tcols, self.pcols])
        self.nt = len(self.tcols)
        self.P = len(model.layout.point_column)
        self.lam = 1e-4
        self.seconds = 0.0
        self.calls = 0

    def _cost(self, theta, target):
        if np.any(self.model.depths(theta) <= self.min_depth):
            return np.inf
        return float(np.sum((pixel_errors(self.model, theta, self.scale) - target) ** 2))

    def _solve(self, H: sp.csr_matrix, g: np.ndarray, lam: float) -> np.ndarray:
        nt, P, order = self.nt, self.P, self.order
        H = H[order][:, order]  # [dense columns, point columns]: the point block is 3 x 3 block diagonal
        g = g[order]
        diag = H.diagonal()
        Hd = (H + sp.diags(lam * np.maximum(diag, 1e-12))).tocsr()
        Htt = Hd[:nt, :nt].toarray()
        Htx = Hd[:nt, nt:]
        Hxx = Hd[nt:, nt:].tocoo()
        blocks = np.zeros((P, 3, 3))
        blocks[Hxx.row // 3, Hxx.row % 3, Hxx.col % 3] = Hxx.data
        inv = np.linalg.inv(blocks)
        Binv = sp.bsr_matrix((inv, np.arange(P), np.arange(P + 1)), shape=(3 * P, 3 * P)).tocsr()
        gt, gx = g[:nt], g[nt:]
        if nt:
            S = Htt - (Htx @ Binv @ Htx.T).toarray()
            rhs = gt - Htx @ (Binv @ gx)
            dt = np.linalg.solve(S, rhs)
        else:
            dt = np.zeros(0)
        dx = Binv @ (gx - Htx.T @ dt)
        step = np.empty(len(order))
        step[order] = np.concatenate([dt, dx])
        return step

    def __call__(self, target: np.ndarray, theta: np.ndarray) -> np.ndarray:
        t0 = time.perf_counter()
        cost = self._cost(theta, target)
        for _ in range(self.iterations):
            J = error_jacobian(self.model, theta, self.scale)
            f = (pixel_errors(self.model, theta, self.scale) - target).ravel()
            H = (J.T @ J).tocsr()
            g = -(J.T @ f)
            for _ in range(10):  # LM damping search
                step = self._solve(H, g, self.lam)
                cand = theta + step
                c = self._cost(cand, target)
                if c <= cost:
                    theta, cost = cand, c
                    self.lam = max(self.lam / 3.0, 1e-9)
                    break
                self.lam *= 4.0
        self.calls += 1
        self.seconds += time.perf_counter() - t0
        return theta


# ----------------------------------------------------------------------------
def prox_linf(model: ResidualModel, scale: np.ndarray, theta0: np.ndarray, options: ProxOptions | None = None,
              x_step: Callable | None = None) -> ProxResult:
    """Algorithm 1: minimise max_i ||e_i(theta)||_p (pixels) from ``theta0``.

    ``scale`` (N,) converts normalized residuals to pixels (normalized units
    per pixel). ``x_step(target (N, 2) px, theta) -> theta`` solves (28)
    approximately, with ``target = T - b`` (the moved measurements are
    ``u + T - b``); default: :class:`GaussNewtonXStep`. Usable as the L-inf
    step of other estimators (``sh-prox``).
    """
    o = options or ProxOptions()
    if o.p not in ("1", "2", "inf"):
        raise InputError(f"prox: p must be '1', '2' or 'inf', not {o.p!r}")
    t_start = time.perf_counter()
    scale = np.asarray(scale, float)
    step = x_step or GaussNewtonXStep(model, scale, o.x_step_iterations, o.min_depth)
    theta = np.asarray(theta0, float).copy()
    e = pixel_errors(model, theta, scale)
    if not np.all(np.isfinite(e)) or np.any(model.depths(theta) <= 0):
        raise InputError("prox: the initial model has points behind a camera")
    T, b, rho = e.copy(), np.zeros_like(e), float(o.rho0)
    best_theta, best = theta.copy(), float(row_norms(e, o.p).max())
    history, converged, k, stop = [(0, best, float("nan"), float("nan"), rho)], False, 0, "max_iterations"
    best_at = [best]  # best max error after each iteration
    xs_seconds = 0.0
    for k in range(1, int(o.max_iterations) + 1):
        tx = time.perf_counter()
        theta = step(T - b, theta)  # (28) on u_hat = u + T - b   (32)
        xs_seconds += time.perf_counter() - tx
        e = pixel_errors(model, theta, scale)
        T_prev = T
        T, _ = prox_mixed_norm(b + e, 1.0 / rho, o.p)  # (29)
        db = e - T
        b = b + db  # (30)
        cur = float(row_norms(e, o.p).max()) if np.all(model.depths(theta) > 0) else np.inf
        if cur < best:
            best, best_theta = cur, theta.copy()
        c45 = float(np.linalg.norm(db))
        c44 = float("inf")
        if c45 < o.eps:  # (44) only when (45) holds: it costs a Jacobian
            c44 = float(np.linalg.norm(rho * (error_jacobian(model, theta, scale).T @ (T - T_prev).ravel())))
        if k % 10 == 0 or c45 < o.eps:
            history.append((k, cur, c44, c45, rho))
        rho *= o.eta  # (31), (39)
        if c44 < o.eps and c45 < o.eps:
            converged, stop = True, "(44)-(45)"
            break
        if c45 < o.eps and k >= o.stall_window:
            past = best_at[k - o.stall_window]
            if past - best <= o.stall_tol * best:
                converged, stop = True, "stall"
                break
        best_at.append(best)
    seconds = time.perf_counter() - t_start
    logger.debug("prox: %d iterations, max error %.4f px, stop %s, %.2fs (x-step %.2fs)",
                 k, best, stop, seconds, xs_seconds)
    return ProxResult(best_theta, best, k, converged, stop, history, seconds, xs_seconds)


def _context_or_raise(context: EstimateContext | None, model: ResidualModel, sigma: np.ndarray) -> tuple:
    if context is None or context.initial_theta is None:
        raise InputError("prox needs the input model as initialisation (an EstimateContext with initial_theta)")
    scale = context.norm_per_px if context.norm_per_px is not None else sigma
    return context.initial_theta, np.asarray(scale, float)


def estimate_prox(model: ResidualModel, sigma: np.ndarray, options: ProxOptions, backend=None,
                  solver_options=None, context: EstimateContext | None = None) -> EstimateResult:
    """Plain L-inf by Algorithm 1; marks no outliers (or those above sigma with ``mark_above_sigma``)."""
    sigma = np.broadcast_to(np.asarray(sigma, float), (model.num_observations,))
    theta0, scale = _context_or_raise(context, model, sigma)
    x_step = context.x_step if options.x_step == "pycolmap" else None
    if options.x_step == "pycolmap" and x_step is None:
        raise InputError("prox: x_step='pycolmap' needs a reconstruction (use x_step='numpy' without one)")
    res = prox_linf(model, scale, theta0, options, x_step)
    err = row_norms(pixel_errors(model, res.theta, scale), options.p)
    outliers = err > sigma / scale if options.mark_above_sigma else np.zeros(model.num_observations, bool)
    return EstimateResult(theta=res.theta, outliers=outliers, depths=model.depths(res.theta),
                          objective=res.max_error,
                          info={"iterations": res.iterations, "converged": res.converged,
                                "max_error_px": res.max_error, "seconds": res.seconds, "stop": res.stop,
                                "x_step_seconds": res.x_step_seconds, "x_step": options.x_step})


# ----------------------------------------------------------------------------
# sh-prox: the Sim-Hartley removal loop with prox as its L-inf step
def row_subset(model: ResidualModel, keep: np.ndarray) -> ResidualModel:
    """The residual model of the observations in ``keep`` (same variables)."""
    idx = np.nonzero(keep)[0]
    rows2 = np.stack([2 * idx, 2 * idx + 1], axis=1).ravel()
    return ResidualModel(model.A[rows2], model.b[rows2], model.C[idx], model.d[idx], model.layout,
                         model.fixed_translations)


@dataclass(frozen=True)
class ShProxResult:
    """Output of :func:`prox_sh`."""

    theta: np.ndarray  # the last cycle's estimate
    outliers: np.ndarray  # (N,) bool, the removed observations
    info: dict  # cycles, iterations, prox_seconds, removed, final_max_over_sigma


def prox_sh(model: ResidualModel, sigma_px: np.ndarray, scale: np.ndarray, theta0: np.ndarray,
            options: ShProxOptions | None = None) -> ShProxResult:
    """Remove the support set of the L-inf solution until max error <= sigma (pixels) or max_removed.

    ``sigma_px`` is per
    observation in pixels. The L-inf step is :func:`prox_linf` (warm-started
    from the previous cycle); any function with its signature can stand in.
    """
    o = options or ShProxOptions()
    N = model.num_observations
    active = np.ones(N, bool)
    theta = np.asarray(theta0, float)
    cycles, iterations, seconds, max_hist = 0, 0, 0.0, []
    limit = int(o.max_removed * N)
    for cycles in range(1, int(o.max_cycles) + 1):
        sub = row_subset(model, active)
        step_opts = o if cycles == 1 else replace(o, max_iterations=o.cycle_iterations)
        res = prox_linf(sub, scale[active], theta, step_opts)
        theta, iterations, seconds = res.theta, iterations + res.iterations, seconds + res.seconds
        err = row_norms(pixel_errors(sub, theta, scale[active]), o.p)
        ratio = err / sigma_px[active]  # in units of sigma: one threshold for every observation
        max_hist.append(float(ratio.max()))
        if ratio.max() <= 1.0:
            break
        support = ratio >= (1.0 - o.support_tol) * ratio.max()
        if (~active).sum() + support.sum() > limit:
            logger.warning("sh-prox: stopped at the max_removed limit (%d observations)", limit)
            break
        act_idx = np.nonzero(active)[0]
        active[act_idx[support]] = False
    info = {"cycles": cycles, "iterations": iterations, "prox_seconds": seconds,
            "removed": int((~active).sum()), "final_max_over_sigma": max_hist[-1] if max_hist else float("nan")}
    return ShProxResult(theta, ~active, info)


def estimate_sh_prox(model: ResidualModel, sigma: np.ndarray, options: ShProxOptions, backend=None,
                     solver_options=None, context: EstimateContext | None = None) -> EstimateResult:
    """Sim-Hartley removal with Algorithm 1 as the L-inf solver: no LP at all."""
    if options.mark_above_sigma:  # inherited from ProxOptions; the removal loop decides the outliers itself
        raise InputError("mark_above_sigma (--flag-above-sigma) does not apply to estimator 'sh-prox' "
                         "(it is used by: linf, prox)")
    sigma = np.broadcast_to(np.asarray(sigma, float), (model.num_observations,))
    theta0, scale = _context_or_raise(context, model, sigma)
    removal = prox_sh(model, sigma / scale, scale, theta0, options)
    theta, outliers, info = removal.theta, removal.outliers, removal.info
    err = row_norms(pixel_errors(model, theta, scale), options.p)
    return EstimateResult(theta=theta, outliers=outliers, depths=model.depths(theta),
                          objective=float(err[~outliers].max()) if (~outliers).any() else float("nan"), info=info)
