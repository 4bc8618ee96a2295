"""The decision stage: a calibrated threshold and per-observation decisions the LP band cannot absorb.

Stage 1 (an estimator, by default the ``l1`` LP) gives a robust global
estimate and a first outlier set. Its own rule (slack / depth > sigma / 4)
lets a corrupted observation hide: the band allows every residual up to
sigma, so the LP moves the point until the corrupted observation and its
genuine neighbours all fit inside it. Stage 2 (:func:`refit_decide`) decides
each observation again against a fit that does not include it:

1. the cameras are fixed (the input's or stage 1's, whichever the stage-1
   inliers fit better: :func:`choose_cameras`);
2. the start set is the observations that stage 1 kept *and* whose residual
   under that geometry is within the threshold;
3. every point is re-triangulated by least squares (Gauss-Newton on its 3
   coordinates, all points at once) from the current inliers only;
4. every observation is tested against its point: an inlier by its residual,
   an excluded one by its prediction residual (the point was fitted without
   it, so it cannot pull the point towards itself);
5. repeat 3-4 until the set is stable.

The threshold (:func:`calibrated_threshold`): the inlier noise is estimated
robustly per camera (1.4826 x the median absolute residual coordinate, each
camera with enough observations on its own, the others on the pooled value),
and an observation is an outlier when its pixel residual exceeds

    tau_c = max(sigma_c sqrt(chi2_2^-1(1 - alpha)),  tau_mapper)

alpha is the false-alarm level of one observation under Gaussian noise
(default 1e-4: 4.29 sigma_c), and tau_mapper the mapper's own filter
(COLMAP's and GLOMAP's default ``max_reproj_error``, 4 px). Real models are
not Gaussian: on the six models in the shared data 0.5% of the genuine
residuals lie above 3.9-7.1 sigma (3.3-3.75 px), up to the mapper's 4 px, so a
Gaussian quantile alone removed 6-9% of the good observations of a shipped
model (drone_indoor_tello). Genuine residuals up to tau_mapper are what the mapper itself
accepted, so the threshold never goes below it. Measured in docs/results.md
("Detection").

Everything here is numpy on a :class:`~colmap_linf.scene.Scene`; the triangulation's sums run as one compiled
pass (``triangulation_sums`` of ``colmap_linf/_ckernels.c``; numba's :mod:`._decision_kernels` where the extension
was not built; the same bits).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..errors import InputError
from ..scene import Scene, subset


@dataclass
class DecisionOptions:
    """Options of the decision stage; every field has a default."""

    false_alarm: float = 1e-4  # per-observation false-alarm level of the Gaussian noise model
    mapper_max_error_px: float = 4.0  # the mapper's own filter: the threshold never goes below it (0 = no floor)
    cameras: str = "auto"  # "auto" (the better fit of the two), "input" or "estimate" (stage 1's)
    max_iterations: int = 10  # refit / test rounds at most
    free_iterations: int = 5  # rounds that may add observations back; later rounds only remove
    gauss_newton_steps: int = 3  # triangulation steps per round
    min_camera_observations: int = 200  # cameras with fewer observations use the pooled noise level
    studentized_factor: float = 1.15  # outlier when the studentized residual exceeds this x tau (inf: residual only)


@dataclass
class Threshold:
    """The outlier threshold of every observation, and how it was chosen."""

    tau_px: np.ndarray  # (N,) pixels
    noise_px: float  # pooled robust noise level (per coordinate)
    noise_px_per_camera: dict  # camera id -> noise level used
    rule: str

    def record(self) -> dict:
        taus = np.unique(np.round(self.tau_px, 6))
        return {"rule": self.rule, "noise_px": self.noise_px,
                "threshold_px_min": float(taus.min()) if len(taus) else float("nan"),
                "threshold_px_max": float(taus.max()) if len(taus) else float("nan"),
                "noise_px_per_camera": {str(k): v for k, v in self.noise_px_per_camera.items()}}


def robust_noise(r_px: np.ndarray) -> float:
    """1.4826 x median |residual coordinate| (pixels) of the finite rows of ``r_px`` (M, 2)."""
    r = r_px[np.all(np.isfinite(r_px), axis=1)]
    return float(1.4826 * np.median(np.abs(r))) if len(r) else float("nan")


def calibrated_threshold(r_px: np.ndarray, camera_ids: np.ndarray, options: DecisionOptions | None = None,
                         valid: np.ndarray | None = None) -> Threshold:
    """The per-observation threshold tau (pixels) from the residuals ``r_px`` (N, 2) of the input.

    ``camera_ids`` (N,) names each observation's camera; ``valid`` (N,) masks
    the observations to estimate the noise from (in front of the camera).
    """
    o = options or DecisionOptions()
    if not 0 < o.false_alarm < 1:
        raise ValueError("false_alarm must lie in (0, 1)")
    valid = np.all(np.isfinite(r_px), axis=1) if valid is None else valid & np.all(np.isfinite(r_px), axis=1)
    pooled = robust_noise(r_px[valid])
    if not np.isfinite(pooled):
        raise ValueError("no finite residual to estimate the noise from")
    k = float(np.sqrt(-2.0 * np.log(o.false_alarm)))  # chi2 with 2 dof: P(|r|^2 > k^2 sigma^2) = exp(-k^2 / 2)
    cams, inv = np.unique(camera_ids, return_inverse=True)
    inv_valid = inv[valid]
    counts = np.bincount(inv_valid, minlength=len(cams))
    # per camera: the median over both coordinates of its rows, grouped by one stable sort by camera
    # (a median does not depend on the order of its values; one camera needs no sort)
    both = np.abs(r_px[valid])
    if len(cams) > 1:
        both = both[np.argsort(inv_valid, kind="stable")]
    ends = np.cumsum(counts)
    noise = np.full(len(cams), pooled)
    for c in np.nonzero(counts >= max(1, int(o.min_camera_observations)))[0]:  # one per camera
        noise[c] = 1.4826 * float(np.median(both[ends[c] - counts[c]:ends[c]]))
    tau_cam = np.maximum(k * noise, float(o.mapper_max_error_px))
    rule = (f"max(sigma_camera x {k:.2f} (Gaussian, false alarm {o.false_alarm:g}), "
            f"mapper bound {o.mapper_max_error_px:g} px)")
    return Threshold(tau_px=tau_cam[inv], noise_px=pooled,
                     noise_px_per_camera={int(c): float(n) for c, n in zip(cams, noise)}, rule=rule)


def fixed_threshold(tau_px: float, num_observations: int) -> Threshold:
    """A threshold the user gave (``--sigma``: tau = (1 + outlier_factor) sigma)."""
    return Threshold(np.full(num_observations, float(tau_px)), float("nan"), {}, f"given: {tau_px:g} px")


# ----------------------------------------------------------------------------------------------
def pixel_residuals(scene: Scene, frame_translations: np.ndarray, points: np.ndarray,
                    rotations: ObsRotations | None = None):
    """(N, 2) residuals in pixels (local pixel scale) and (N,) depths.

    ``rotations``: :func:`obs_rotations` of ``scene``, when the caller has them (the same numbers).
    """
    if rotations is None:
        r, z = scene.normalized_residuals(frame_translations, points)
    else:
        xc = _camera_points(scene, rotations, frame_translations, points)
        z = xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            r = scene.obs_uv - xc[:, :2] / z[:, None]
    return r / scene.obs_norm_per_px[:, None], z


_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
_SYM = np.array([[0, 1, 2], [1, 3, 4], [2, 4, 5]])  # (i, j) -> index into _UPPER


@dataclass
class ObsRotations:
    """Every observation's cam_from_world rotation, in the two layouts the fits use.

    The rotations are fixed: every fit and residual on one scene can share them (:func:`obs_rotations`).
    """

    R: np.ndarray  # (N, 3, 3) rotation of each observation: d xc / d X
    Rt: np.ndarray  # (3, 3, N) contiguous, Rt[i, a] = R[:, a, i]: one unknown's column at a time

    def take(self, obs: np.ndarray) -> ObsRotations:
        """Those of the observations ``obs`` (index array): the rotations of ``subset(scene, obs).scene``."""
        return ObsRotations(self.R[obs], np.ascontiguousarray(self.Rt[:, :, obs]))


def obs_rotations(scene: Scene) -> ObsRotations:
    """The :class:`ObsRotations` of ``scene``."""
    R = scene.image_rotations()[scene.obs_image]
    return ObsRotations(R, np.ascontiguousarray(R.transpose(2, 1, 0)))


def _camera_points(scene: Scene, rotations: ObsRotations, frame_translations: np.ndarray,
                   points: np.ndarray) -> np.ndarray:
    """(N, 3) the observed points in their cameras' frames (the products of :meth:`Scene.camera_points`)."""
    t = scene.image_translations(frame_translations)[scene.obs_image]
    return np.einsum("nab,nb->na", rotations.R, np.asarray(points, float)[scene.obs_point]) + t


@dataclass
class _Normal:
    """The Gauss-Newton pieces of :func:`_normal_equations`."""

    H: np.ndarray  # (n, 3, 3) weighted normal matrices
    g: np.ndarray  # (n, 3) right-hand sides
    z: np.ndarray  # (N,) depths
    r: np.ndarray  # (N, 2) pixel residuals
    J: np.ndarray | None = None  # (N, 2, 3) their Jacobians (only when asked for)


def _normal_equations(scene: Scene, xc: np.ndarray, rays: ObsRotations, w: np.ndarray, group: np.ndarray, n: int,
                      jacobian: bool = False) -> _Normal:
    """Gauss-Newton pieces of the pixel residuals at the camera-frame points ``xc`` (N, 3).

    ``rays.Rt`` holds d xc / d(unknown) (the rotation for a point), ``group`` (N,) the unknown each
    observation belongs to, ``n`` their number. The Jacobian is formed unknown by unknown in the
    (3, 2, N) layout the sums need (the same products as the (N, 2, 3) one); ``jacobian`` also
    returns it as (N, 2, 3).
    """
    s = scene.obs_norm_per_px
    z = xc[:, 2]
    wk = np.where(z > 0, np.asarray(w, float), 0.0)
    zs = np.where(z > 0, z, 1.0)
    proj = xc[:, :2] / zs[:, None]
    r = (scene.obs_uv - proj) / s[:, None]
    # d proj / d xc = (1/z) [[1, 0, -x], [0, 1, -y]], in pixels; Jw[i, a] = J[:, a, i]
    Jw = np.multiply(np.ascontiguousarray(proj.T)[None], rays.Rt[:, 2:3, :])
    np.subtract(rays.Rt[:, :2, :], Jw, out=Jw)
    Jw /= zs * s
    # the 6 distinct entries of the weighted J^T J, then g = J^T r: two products, a sum and the weight each
    # (the same operations as on the (N, 2, 3) Jacobian), summed by point with one bincount each
    r0, r1 = np.ascontiguousarray(r[:, 0]), np.ascontiguousarray(r[:, 1])
    a, b = np.empty(len(s)), np.empty(len(s))

    def weighted_sum(x0, y0, x1, y1):
        np.multiply(x0, y0, out=a)
        np.multiply(x1, y1, out=b)
        np.add(a, b, out=a)
        np.multiply(a, wk, out=a)
        return np.bincount(group, weights=a, minlength=n)

    H = np.stack([weighted_sum(Jw[i, 0], Jw[j, 0], Jw[i, 1], Jw[j, 1]) for i, j in _UPPER], 1)[:, _SYM]
    g = np.stack([weighted_sum(Jw[i, 0], r0, Jw[i, 1], r1) for i in range(3)], 1)
    J = np.ascontiguousarray(Jw.transpose(2, 1, 0)) if jacobian else None
    return _Normal(H, g, z, r, J)


def _inverse3(H: np.ndarray, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
    """Batched inverse of symmetric 3x3 matrices by the adjugate; (inverses, regular) with det/trace^3 > tol."""
    a, b, c = H[:, 0, 0], H[:, 0, 1], H[:, 0, 2]
    d, e, f = H[:, 1, 1], H[:, 1, 2], H[:, 2, 2]
    A = np.empty_like(H)
    A[:, 0, 0] = d * f - e * e
    A[:, 0, 1] = A[:, 1, 0] = c * e - b * f
    A[:, 0, 2] = A[:, 2, 0] = b * e - c * d
    A[:, 1, 1] = a * f - c * c
    A[:, 1, 2] = A[:, 2, 1] = b * c - a * e
    A[:, 2, 2] = a * d - b * b
    det = a * A[:, 0, 0] + b * A[:, 0, 1] + c * A[:, 0, 2]
    tr = np.maximum(a + d + f, 1e-300)
    regular = det > tol * tr ** 3
    return A / np.where(regular, det, 1.0)[:, None, None], regular


def _clipped_mahalanobis(C: np.ndarray, r: np.ndarray, floor: float) -> np.ndarray:
    """sqrt(r^T C^+ r) for symmetric 2x2 C (N, 2, 2), leaving out eigen-directions with eigenvalue <= floor."""
    a, b, d = C[:, 0, 0], C[:, 0, 1], C[:, 1, 1]
    m = 0.5 * (a + d)
    h = np.sqrt(0.25 * (a - d) ** 2 + b * b)
    lo, hi = m - h, m + h
    det = a * d - b * b
    full = (r[:, 0] ** 2 * d - 2 * b * r[:, 0] * r[:, 1] + r[:, 1] ** 2 * a) / np.where(lo > floor, det, 1.0)
    # only the large eigenvalue: its eigenvector (b, hi - a), or (hi - d, b); any unit vector when C is scalar
    v1 = np.stack([b, hi - a], 1)
    v2 = np.stack([hi - d, b], 1)
    v = np.where((np.abs(hi - a) >= np.abs(hi - d))[:, None], v1, v2)
    nv = np.linalg.norm(v, axis=1)
    v = np.where(nv[:, None] > 1e-12, v / np.maximum(nv, 1e-300)[:, None], np.array([1.0, 0.0]))
    one = np.einsum("na,na->n", v, r) ** 2 / np.maximum(hi, 1e-300)
    return np.sqrt(np.where(lo > floor, full, np.where(hi > floor, one, 0.0)))


def studentized(scene: Scene, frame_translations: np.ndarray, points: np.ndarray,
                inliers: np.ndarray, rotations: ObsRotations | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(N,) studentized residual of every observation, in pixels: sqrt(r^T C^+ r); and (N,) its residual if included.

    ``points`` must be the least-squares fit of ``inliers``. For an inlier,
    C = I - J H^-1 J^T (the covariance of its residual, in units of the noise,
    H including it): this is its leave-one-out residual standardised by its own
    spread, so an observation that pulled its point towards itself is judged
    as if it had not. For an excluded observation, C = I + J H^-1 J^T (the
    spread of its prediction error, H without it). Both are the same
    statistic of the linearized model, so an observation's decision does not
    depend on which side of the set it starts. Directions that the rest of the
    track cannot predict (along the epipolar line of a 2-view track;
    eigenvalues of C below 0.05) are left out. Points with a singular H give inf.
    The second array is |r| for an inlier and |(I + J H^-1 J^T)^-1 r| for an
    excluded one: the residual it would have once included (linearized).
    """
    rays = obs_rotations(scene) if rotations is None else rotations
    xc = _camera_points(scene, rays, frame_translations, points)
    ne = _normal_equations(scene, xc, rays, inliers.astype(float), scene.obs_point, scene.num_points, True)
    r, J, z = ne.r, ne.J, ne.z
    Hi, regular = _inverse3(ne.H)
    Q = np.matmul(np.matmul(J, Hi[scene.obs_point]), J.transpose(0, 2, 1))  # J H^-1 J^T
    C = np.eye(2)[None] + np.where(inliers, -1.0, 1.0)[:, None, None] * Q
    stat = _clipped_mahalanobis(C, r, 0.05)
    r_in = r.copy()
    out = ~inliers
    if out.any():
        Co = C[out]
        det = Co[:, 0, 0] * Co[:, 1, 1] - Co[:, 0, 1] * Co[:, 1, 0]
        inv = np.stack([np.stack([Co[:, 1, 1], -Co[:, 0, 1]], -1), np.stack([-Co[:, 1, 0], Co[:, 0, 0]], -1)], 1)
        with np.errstate(all="ignore"):
            r_in[out] = np.einsum("nab,nb->na", inv, r[out]) / np.maximum(det, 1e-300)[:, None]
    size = np.linalg.norm(r_in, axis=1)
    bad = ~regular[scene.obs_point] | (z <= 0) | ~np.all(np.isfinite(r), axis=1)
    stat[bad] = np.inf
    size[bad] = np.inf
    return stat, size


def triangulate(scene: Scene, frame_translations: np.ndarray, points: np.ndarray, weights: np.ndarray,
                steps: int = 3, rotations: ObsRotations | None = None) -> np.ndarray:
    """Least-squares points (P, 3) with the cameras fixed: Gauss-Newton on the weighted pixel residuals.

    Points whose weighted normal matrix is singular (fewer than two rays) keep
    their position. Vectorized: one batched 3x3 solve per step; the sums of a step in one kernel pass when
    the kernels are available (:func:`_kernels`, the same bits as the numpy path).
    """
    rays = obs_rotations(scene) if rotations is None else rotations
    t = scene.image_translations(frame_translations)[scene.obs_image]
    X = np.array(points, float, copy=True)
    kernels = _kernels()
    if kernels is not None:
        R, t = np.ascontiguousarray(rays.R, float), np.ascontiguousarray(t, float)
        uv, s = np.ascontiguousarray(scene.obs_uv, float), np.ascontiguousarray(scene.obs_norm_per_px, float)
        w, obs_point = np.ascontiguousarray(weights, float), np.ascontiguousarray(scene.obs_point, np.int64)
        H6, g = np.empty((scene.num_points, 6)), np.empty((scene.num_points, 3))
    for _ in range(int(steps)):
        if kernels is not None:
            kernels.triangulation_sums(R, X, t, obs_point, uv, s, w, H6, g)
            H = H6[:, _SYM]
        else:
            xc = _rotated(rays.R, X[scene.obs_point]) + t
            ne = _normal_equations(scene, xc, rays, weights, scene.obs_point, scene.num_points)
            H, g = ne.H, ne.g
        Hi, regular = _inverse3(H, 1e-12)
        X += np.where(regular[:, None], np.einsum("pij,pj->pi", Hi, g), 0.0)
    return X


def _rotated(R: np.ndarray, X: np.ndarray) -> np.ndarray:
    """(N, 3) ``R_n X_n``, summed coordinate by coordinate (the order of the numba kernel; einsum's differs in
    the last bit)."""
    return R[:, :, 0] * X[:, None, 0] + R[:, :, 1] * X[:, None, 1] + R[:, :, 2] * X[:, None, 2]


def _kernels():
    """The module with ``triangulation_sums``: the compiled kernels, else :mod:`._decision_kernels` (numba), or
    None: neither usable, or the numpy path forced (``COLMAP_LINF_FAST_KERNELS=numpy``), as for the ``fast``
    solver's kernels."""
    from ..solvers import fast_ipm

    kernels = fast_ipm.load_kernels()
    if kernels is None:
        return None
    if hasattr(kernels, "triangulation_sums"):  # the compiled module holds both
        return kernels
    try:
        from . import _decision_kernels
    except (ImportError, RuntimeError):  # numba's RuntimeError: no writable cache dir (load_kernels logs it)
        if fast_ipm.KERNELS == "numba":  # forced: fail as the solver's kernels do
            raise
        return None
    return _decision_kernels


@dataclass
class RefitResult:
    """What :func:`refit_decide` returns."""

    inliers: np.ndarray  # (N,) bool
    points: np.ndarray  # (P, 3) least-squares points of the inliers
    iterations: int
    converged: bool
    record: dict = field(default_factory=dict)


def refit_decide(scene: Scene, frame_translations: np.ndarray, points: np.ndarray, start: np.ndarray,
                 tau_px: np.ndarray, options: DecisionOptions | None = None,
                 rotations: ObsRotations | None = None) -> RefitResult:
    """Stage 2: re-triangulate from the inliers only, test every observation, until stable.

    ``start`` (N,) is the first inlier set (typically: kept by stage 1 and
    within ``tau_px`` under the chosen geometry). Observations behind their
    camera are outliers. ``rotations``: :func:`obs_rotations` of ``scene``, if at hand.
    """
    o = options or DecisionOptions()
    rot = obs_rotations(scene) if rotations is None else rotations
    inl = np.asarray(start, bool).copy()
    X = np.array(points, float, copy=True)
    T = np.asarray(frame_translations, float)
    stat = np.empty(scene.num_observations)
    size = np.empty(scene.num_observations)
    active = None  # points to refit and test this round (None: every point)
    converged, it = False, 0
    while it < int(o.max_iterations):
        it += 1
        steps = o.gauss_newton_steps if it == 1 else 1
        if active is None:
            X = triangulate(scene, T, X, inl.astype(float), steps, rot)
            stat[:], size[:] = studentized(scene, T, X, inl, rot)
        else:  # only the points whose set changed last round: the others' fit and statistics stand
            part = subset(scene, active[scene.obs_point])
            obs, T_p = part.observations, T[part.frames]
            rot_p = rot.take(obs)
            X_p = triangulate(part.scene, T_p, X[part.points], inl[obs].astype(float), steps, rot_p)
            stat[obs], size[obs] = studentized(part.scene, T_p, X_p, inl[obs], rot_p)
            X[part.points] = X_p
        new = (size <= tau_px) & (stat <= o.studentized_factor * tau_px)
        if it > o.free_iterations:  # then only removals: the set shrinks until stable (no oscillation)
            new &= inl
        changed = new != inl
        if not changed.any():
            converged = True
            break
        active = np.zeros(scene.num_points, bool)
        active[scene.obs_point[changed]] = True
        inl = new
    return RefitResult(inl, X, it, converged,
                       {"start_inliers": int(np.sum(start)), "studentized_factor": o.studentized_factor,
                        "inliers": int(inl.sum()), "iterations": it,
                        "converged": converged})


def consensus(scene: Scene, frame_translations: np.ndarray, points: np.ndarray, inliers: np.ndarray,
              tau_px: np.ndarray, steps: int = 3, rotations: ObsRotations | None = None) -> tuple[int, float]:
    """How many of ``inliers`` lie within ``tau_px`` once re-triangulated with these cameras, and their median error."""
    rot = obs_rotations(scene) if rotations is None else rotations
    X = triangulate(scene, frame_translations, points, inliers.astype(float), steps, rot)
    r, z = pixel_residuals(scene, frame_translations, X, rot)
    d = np.where(z > 0, np.linalg.norm(r, axis=1), np.inf)
    ok = inliers & (d <= tau_px)
    return int(ok.sum()), float(np.median(d[ok])) if ok.any() else float("inf")


def point_consensus(scene: Scene, frame_translations: np.ndarray, points: np.ndarray, sets: list,
                    tau_px: np.ndarray, steps: int = 3, rotations: ObsRotations | None = None) -> np.ndarray:
    """Per point, the start set of largest consensus among ``sets`` (each (N,) bool), ties to the earlier set.

    Each set is re-triangulated (least squares, cameras fixed); its consensus at a point is the number of
    the point's observations within ``tau_px`` of the new point (in front of the camera). Returns (N,) bool:
    at every point, the observations within ``tau_px`` under the winning set's point. A point where no set
    triangulates keeps the first set.
    """
    P = scene.num_points
    rot = obs_rotations(scene) if rotations is None else rotations
    best = np.full(P, -1)
    out = np.asarray(sets[0], bool).copy()
    for s in sets:
        s = np.asarray(s, bool)
        X = triangulate(scene, frame_translations, points, s.astype(float), steps, rot)
        r, z = pixel_residuals(scene, frame_translations, X, rot)
        ok = (z > 0) & (np.linalg.norm(r, axis=1) <= tau_px)
        score = np.bincount(scene.obs_point[ok], minlength=P)
        score[np.bincount(scene.obs_point[s], minlength=P) < 2] = -1  # fewer than two rays: no triangulation
        win = score > best
        best = np.where(win, score, best)
        take = win[scene.obs_point]
        out[take] = ok[take]
    return out


def choose_cameras(scene: Scene, candidates: dict, kept: np.ndarray, tau_px: np.ndarray,
                   mode: str = "auto", rotations: ObsRotations | None = None) -> tuple[str, dict]:
    """The camera set stage 2 uses: ``candidates`` maps a name to (frame_translations, points).

    ``mode`` "auto" picks the candidate under which the most stage-1 inliers
    ``kept`` lie within the threshold after re-triangulation (the larger
    consensus; the smaller median error breaks ties); otherwise the named one.
    Candidates that hold one camera set (every pose fixed, ``--fix-cameras``) are not compared: the first,
    the input's, is taken (their points alone would decide, and an L-inf estimate's points, ``sh-prox``'s
    or ``prox``'s, started the refit where the input's points readmit what stage 1 removed).
    Returns the name and, per candidate compared, the consensus and the median error (pixels): {} when none
    was (a named mode, or one camera set).
    """
    if mode != "auto":
        return mode, {}
    first = next(iter(candidates))
    if all(np.array_equal(t, candidates[first][0]) for t, _ in candidates.values()):
        return first, {}
    rot = obs_rotations(scene) if rotations is None else rotations
    quality = {name: consensus(scene, t, X, kept, tau_px, rotations=rot) for name, (t, X) in candidates.items()}
    best = max(quality, key=lambda n: (quality[n][0], -quality[n][1]))
    return best, {n: {"consensus": q[0], "median_px": q[1]} for n, q in quality.items()}


# ---------------------------------------------------------------------------
# stage 2 of clean: the refit decision on the solved observations, far points in place


@dataclass
class RefitStage:
    """What :func:`refit_stage` returns, on the whole scene."""

    outlier: np.ndarray  # (N,) bool: the stage-2 decision (stage 1's outside the solved observations)
    frame_translations: np.ndarray  # (F, 3) the cameras the decision used
    points: np.ndarray  # (P, 3) every point refitted on its inliers
    tau_px: np.ndarray  # (N,) the threshold in force (lowered where the noise was recalibrated)
    info: dict  # the cameras chosen, rounds, the recalibration


def refit_stage(scene: Scene, solved: np.ndarray, stage1_outlier: np.ndarray, t_est: np.ndarray, X_est: np.ndarray,
                tau_px: np.ndarray, cameras: str = "auto", recalibrate: DecisionOptions | None = None):
    """Stage 2 on the observations ``solved`` (N,): see the module docstring.

    ``recalibrate`` (the threshold was calibrated, not given): after the first
    decision the noise is estimated again from the residuals under the refit
    geometry, and where that threshold is lower the test runs once more with it
    (a bundle adjustment that absorbed the errors inflates the input's residuals,
    hence its noise estimate).

    Returns a :class:`RefitStage`; outside ``solved`` the stage-1 values are returned unchanged.
    """
    outlier, t_out, X_out, tau_out = stage1_outlier.copy(), t_est.copy(), X_est.copy(), tau_px.copy()
    if not solved.any():
        return RefitStage(outlier, t_out, X_out, tau_out, {"cameras": None})
    part = subset(scene, solved)
    sub, tau = part.scene, tau_px[part.observations]
    kept1 = ~stage1_outlier[part.observations]
    candidates = {"input": (sub.frame_translations, sub.points), "estimate": (t_est[part.frames], X_est[part.points])}
    if cameras not in candidates and cameras != "auto":
        raise InputError(f"decision_cameras must be 'auto', 'input' or 'estimate', not {cameras!r}")
    rot = obs_rotations(sub)  # shared by every fit below
    name, quality = choose_cameras(sub, candidates, kept1, tau, cameras, rot)
    t_c, X_c = candidates[name]
    r, z = pixel_residuals(sub, t_c, X_c, rot)
    near = (np.linalg.norm(r, axis=1) <= tau) & (z > 0)
    start = kept1 & near
    # a point that the input's BA pulled towards its errors keeps few observations within tau: there the
    # start is, per point, the larger consensus of the chosen geometry's set and stage 1's (ties: geometry)
    n_start = np.bincount(sub.obs_point[start], minlength=sub.num_points)
    n_kept = np.bincount(sub.obs_point[kept1], minlength=sub.num_points)
    pulled = (n_start < np.maximum(2, 0.5 * n_kept))[sub.obs_point]
    if pulled.any():  # on the pulled points' observations only (a few percent)
        pp = subset(sub, pulled)
        start = start.copy()
        start[pp.observations] = point_consensus(
            pp.scene, t_c[pp.frames], X_c[pp.points], [start[pp.observations], near[pp.observations],
                                                       kept1[pp.observations]], tau[pp.observations],
            rotations=rot.take(pp.observations))
    res = refit_decide(sub, t_c, X_c, start, tau, rotations=rot)
    info = {"cameras": name, "camera_fit": quality, **res.record}
    if recalibrate is not None:
        r2, z2 = pixel_residuals(sub, t_c, res.points, rot)
        thr2 = calibrated_threshold(r2, sub.image_camera_ids[sub.obs_image], recalibrate, z2 > 0)
        tau2 = np.minimum(thr2.tau_px, tau)
        info["recalibrated"] = {"noise_px": thr2.noise_px, "threshold_px_min": float(tau2.min()),
                                "threshold_px_max": float(tau2.max()), "lowered": int(np.sum(tau2 < tau))}
        if np.any(tau2 < tau):
            res = refit_decide(sub, t_c, res.points, res.inliers, tau2, recalibrate, rot)
            info.update({k: v for k, v in res.record.items() if k != "start_inliers"})
        tau = tau2
    outlier[part.observations] = ~res.inliers
    t_out[part.frames] = t_c
    X_out[part.points] = res.points
    tau_out[part.observations] = tau
    return RefitStage(outlier, t_out, X_out, tau_out, info)


def far_point_outliers(scene: Scene, far: np.ndarray, solved: np.ndarray, outlier: np.ndarray,
                       frame_translations: np.ndarray, tau_px: np.ndarray) -> tuple[np.ndarray, int]:
    """Points kept out of the LP (``far`` (P,)) keep their position; an observation of theirs whose residual
    exceeds ``tau_px`` under the stage-2 cameras (or that lies behind its camera) is an outlier.

    Only points all of whose frames were solved are tested. Returns the updated (N,) outlier mask and how
    many observations it added. A bundle adjustment can push a point far away to absorb an error (its
    parallax then drops below the angle): without this test its wrong observations were never judged.
    """
    frame_solved = np.zeros(scene.num_frames, bool)
    frame_solved[scene.obs_frame[solved]] = True
    ok = far.copy()
    np.logical_and.at(ok, scene.obs_point, frame_solved[scene.obs_frame])
    test = ok[scene.obs_point]
    if not test.any():
        return outlier, 0
    part = subset(scene, test)
    r, z = pixel_residuals(part.scene, frame_translations[part.frames], part.scene.points)
    bad = (np.linalg.norm(r, axis=1) > tau_px[part.observations]) | (z <= 0)
    out = outlier.copy()
    out[part.observations[bad]] = True
    return out, int(np.sum(bad & ~outlier[part.observations]))
