"""The quasi-convex residual model of Dalalyan & Keriven [1]_, eq. (4).

For observation p the residual is ``r_p = (a_p1.theta + b_p1, a_p2.theta + b_p2)
/ (c_p.theta + d_p)`` with ``theta`` = the free frame translations, then all 3D
points. ``b`` and ``d`` are zero for a plain camera whose frame is free; they
carry the known ``sensor_from_rig`` translation of a rig sensor and the
translation of a fixed frame (the reference frame, or every frame in
triangulation-only mode).

Built with numpy in one pass: no Python loop per observation.

References
----------
.. [1] A. Dalalyan and R. Keriven, "Robust estimation for an inverse problem arising in multiview
   geometry", Journal of Mathematical Imaging and Vision 43(1), 10-23, 2012.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from .. import progress
from ..scene import Scene


@dataclass
class VariableLayout:
    """Where each unknown lives in ``theta``."""

    frame_column: np.ndarray  # (F,) first column of the frame's translation, -1 if fixed
    point_column: np.ndarray  # (P,) first column of the point
    num_variables: int
    scale_column: int = -1  # column of the rig scale lambda (multiplies the sensor offsets), -1 if none

    @property
    def free_frames(self) -> np.ndarray:
        return np.nonzero(self.frame_column >= 0)[0]

    def split(self, theta: np.ndarray, fixed_translations: np.ndarray):
        """theta -> (frame translations (F, 3), points (P, 3))."""
        t = np.array(fixed_translations, dtype=float, copy=True)
        free = self.free_frames
        cols = self.frame_column[free][:, None] + np.arange(3)
        t[free] = theta[cols]
        X = theta[self.point_column[:, None] + np.arange(3)]
        return t, X

    def join(self, frame_translations: np.ndarray, points: np.ndarray) -> np.ndarray:
        theta = np.zeros(self.num_variables)
        free = self.free_frames
        theta[self.frame_column[free][:, None] + np.arange(3)] = frame_translations[free]
        theta[self.point_column[:, None] + np.arange(3)] = points
        if self.scale_column >= 0:
            theta[self.scale_column] = 1.0
        return theta


@dataclass
class ResidualModel:
    """Sparse residual model: A (2N x M), b (2N), C (N x M), d (N)."""

    A: sp.csr_matrix  # rows 2p, 2p+1: the two coordinates of observation p
    b: np.ndarray
    C: sp.csr_matrix  # row p: the depth of observation p
    d: np.ndarray
    layout: VariableLayout
    fixed_translations: np.ndarray  # (F, 3) values of the fixed frames (others ignored)
    obs_point: np.ndarray | None = None  # (N,) point index of each observation (structure hint for solvers)
    obs_frame: np.ndarray | None = None  # (N,) frame index of each observation (structure hint for solvers)
    # (M,) the input placement in this model's variables and gauge (input_theta), when the caller knows it: a
    # start for the estimators that take one (linf); None: unknown. Kept by scale_residuals and (its columns)
    # by restrict
    theta_input: np.ndarray | None = None

    @property
    def num_observations(self) -> int:
        return self.C.shape[0]

    @property
    def num_variables(self) -> int:
        return self.C.shape[1]

    def observation_rows(self) -> np.ndarray | None:
        """(N, 3, 6): the rows ``a_p1``, ``a_p2``, ``c_p`` of each observation on its 6 slots (its point's
        x, y, z columns, then its frame's; 0 for a fixed frame), read from A and C once per model and kept.

        None without the structure hints (``obs_point`` / ``obs_frame``), with a rig scale column, or when a
        row touches another column. Vectorized over the nonzeros, OBS_ROWS_CHUNK observations at a time
        (the temporaries of a large model).
        """
        if "_rows" not in self.__dict__:
            self._rows = _observation_rows(self)
        return self._rows

    def numerators(self, theta: np.ndarray) -> np.ndarray:
        return (self.A @ theta + self.b).reshape(-1, 2)

    def depths(self, theta: np.ndarray) -> np.ndarray:
        return self.C @ theta + self.d

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        """(N, 2) residuals in normalized image units (sign: u - projection)."""
        with np.errstate(divide="ignore", invalid="ignore"):
            return self.numerators(theta) / self.depths(theta)[:, None]


def input_theta(scene: Scene, model: ResidualModel, ref: int) -> np.ndarray:
    """The input model as theta in the gauge with frame ``ref`` fixed at the origin (t_ref = 0).

    World points move by the reference centre c: X' = X - c, t_f' = t_f + R_f c.
    """
    c = scene.frame_centers()[ref]
    t = scene.frame_translations + np.einsum("fab,b->fa", scene.frame_rotations, c)
    return model.layout.join(t, scene.points - c)


OBS_ROWS_CHUNK = 200_000  # observations per chunk of ResidualModel.observation_rows


def observation_slots(col: np.ndarray, pcol: np.ndarray, fcol: np.ndarray) -> np.ndarray:
    """The slot (0-2 its point's x, y, z; 3-5 its frame's) of each column ``col`` in the observation whose point
    and frame start at ``pcol`` / ``fcol`` (-1: a fixed frame); -1 for a column outside both."""
    dp, df = col - pcol, col - fcol
    return np.where((dp >= 0) & (dp < 3), dp, np.where((fcol >= 0) & (df >= 0) & (df < 3), 3 + df, -1))


def _observation_rows(model: ResidualModel) -> np.ndarray | None:
    if model.obs_point is None or model.obs_frame is None or model.layout.scale_column >= 0:
        return None
    N = model.num_observations
    pcol = model.layout.point_column[model.obs_point]
    fcol = model.layout.frame_column[model.obs_frame]
    A, C = model.A.tocsr(), model.C.tocsr()
    if not (A.has_canonical_format and C.has_canonical_format):
        A, C = A.copy(), C.copy()
        A.sum_duplicates()
        C.sum_duplicates()
    rows = np.zeros((N, 3, 6))
    for lo in range(0, N, OBS_ROWS_CHUNK):
        hi = min(N, lo + OBS_ROWS_CHUNK)
        for mat, per_obs in ((A, 2), (C, 1)):  # A: rows 2p, 2p + 1 (k = 0, 1); C: row p (k = 2)
            r0, r1 = per_obs * lo, per_obs * hi
            a, b = mat.indptr[r0], mat.indptr[r1]
            row = np.repeat(np.arange(r0, r1), np.diff(mat.indptr[r0: r1 + 1]))
            obs, k = row // per_obs, (row % per_obs if per_obs == 2 else np.full(len(row), 2))
            slot = observation_slots(mat.indices[a:b].astype(np.int64), pcol[obs], fcol[obs])
            if np.any(slot < 0):
                return None
            rows[obs, k, slot] = mat.data[a:b]
    return np.add(rows, 0.0, out=rows)  # -0.0 -> 0.0 (as _rows_of)


@progress.staged("building residual model")
def build_residual_model(scene: Scene, fixed_frames: np.ndarray | None = None,
                         fixed_translations: np.ndarray | None = None, rig_scale: bool = False) -> ResidualModel:
    """Build A, b, C, d for every observation of ``scene``.

    ``fixed_frames`` (bool (F,)) marks frames whose translation is known and
    taken from ``fixed_translations`` (default: the scene's input
    translations); the others are unknowns. Fix at least one frame (the
    gauge) unless all points are fixed by other means.

    ``rig_scale``: the known ``sensor_from_rig`` translations enter as
    ``lambda t_s`` with one more unknown ``lambda`` (last column), so the
    problem stays homogeneous and ``depth >= 1`` stays a pure gauge: the L1
    objective, which favours small depths, cannot shrink the scene against
    the sensor offsets. The metric estimate is ``theta / lambda``.
    """
    F = scene.num_frames
    fixed = np.zeros(F, bool) if fixed_frames is None else np.asarray(fixed_frames, bool)
    t_fixed = scene.frame_translations if fixed_translations is None else fixed_translations
    t_fixed = np.where(fixed[:, None], t_fixed, 0.0)
    layout = _variable_layout(fixed, scene.num_points, rig_scale)
    f_obs = scene.image_frame[scene.obs_image]
    x_coef, t_coef, offsets, (b1, b2, d) = _observation_coefficients(scene, t_fixed, f_obs, rig_scale)
    A, C = _assemble(scene, layout, f_obs, x_coef, t_coef, offsets if rig_scale else None)
    b = np.empty(2 * scene.num_observations)
    b[0::2], b[1::2] = b1, b2
    model = ResidualModel(A.tocsr(), b, C, d, layout, t_fixed, scene.obs_point.copy(), f_obs.copy())
    if not rig_scale:  # the rows per observation are at hand: no need to read them back from A and C
        model._rows = _rows_of(x_coef, t_coef, layout.frame_column[f_obs] >= 0)
    return model


def _rows_of(x_coef, t_coef, frame_free: np.ndarray) -> np.ndarray:
    """(N, 3, 6) of :meth:`ResidualModel.observation_rows` from the coefficients A and C are built from."""
    rows = np.zeros((len(frame_free), 3, 6))
    for k in range(3):
        rows[:, k, :3] = x_coef[k]
        rows[frame_free, k, 3:] = t_coef[k][frame_free]
    return np.add(rows, 0.0, out=rows)  # -0.0 -> 0.0: the zeros A drops read back as 0.0


def _variable_layout(fixed: np.ndarray, P: int, rig_scale: bool) -> VariableLayout:
    """theta = the free frames' translations, then the points, then (``rig_scale``) lambda."""
    F = len(fixed)
    frame_column = np.full(F, -1, dtype=np.int64)
    free = np.nonzero(~fixed)[0]
    frame_column[free] = 3 * np.arange(len(free))
    point_column = 3 * len(free) + 3 * np.arange(P, dtype=np.int64)
    M = 3 * len(free) + 3 * P + (1 if rig_scale else 0)
    return VariableLayout(frame_column, point_column, M, M - 1 if rig_scale else -1)


def _observation_coefficients(scene: Scene, t_fixed: np.ndarray, f_obs: np.ndarray, rig_scale: bool):
    """Per observation: the coefficients on its point ((ax1, ax2, cx), each (N, 3)) and on its frame
    translation ((at1, at2, ct)), the sensor offsets (off1, off2, offd) and the constants (b1, b2, d)."""
    img = scene.obs_image
    Rs = [np.ascontiguousarray(scene.sensor_rotations[:, k])[img] for k in range(3)]  # rows of R_s, (N, 3) each
    Ri = scene.image_rotations()  # R_s R_f once per image (the same products as per observation)
    Rc = [np.ascontiguousarray(Ri[:, k])[img] for k in range(3)]  # rows of R_c = R_s R_f
    ts = scene.sensor_translations[img]  # (N,3)
    u = scene.obs_uv[:, 0:1]
    v = scene.obs_uv[:, 1:2]
    # coefficients on the point X and on the frame translation t_f
    ax1, ax2, cx = u * Rc[2] - Rc[0], v * Rc[2] - Rc[1], Rc[2]
    at1, at2, ct = u * Rs[2] - Rs[0], v * Rs[2] - Rs[1], Rs[2]
    # constants: the sensor offset, plus the contribution of fixed frames
    t_obs = t_fixed[f_obs]
    off1, off2, offd = u[:, 0] * ts[:, 2] - ts[:, 0], v[:, 0] * ts[:, 2] - ts[:, 1], ts[:, 2]
    b1 = np.einsum("na,na->n", at1, t_obs)
    b2 = np.einsum("na,na->n", at2, t_obs)
    d = np.einsum("na,na->n", ct, t_obs)
    if not rig_scale:
        b1, b2, d = b1 + off1, b2 + off2, d + offd
    return (ax1, ax2, cx), (at1, at2, ct), (off1, off2, offd), (b1, b2, d)


def _assemble(scene: Scene, layout: VariableLayout, f_obs: np.ndarray, x_coef, t_coef, offsets):
    """The sparse A (2N x M) and C (N x M); ``offsets`` (rig scale) fill the lambda column.

    Built directly in CSR form: each row holds its frame's 3 columns (when the
    frame is free), its point's 3 and (rig scale) lambda's, which is already
    the sorted column order. A drops the coefficients that are exactly zero, C
    keeps them unless there is a lambda column: the entries of the sums of
    single-block matrices this replaces (scipy's sparse sum drops zeros).
    """
    N, M = scene.num_observations, layout.num_variables
    (ax1, ax2, cx), (at1, at2, ct) = x_coef, t_coef
    K = 6 if offsets is None else 7  # entries per row at most: frame (3), point (3), lambda
    idx = np.int32 if max(2 * K * N, M, 2 * N) < np.iinfo(np.int32).max else np.int64
    fcol0 = layout.frame_column[f_obs].astype(idx)
    cols = np.empty((N, K), dtype=idx)
    cols[:, :3] = fcol0[:, None] + np.arange(3, dtype=idx)
    cols[:, 3:6] = layout.point_column[scene.obs_point].astype(idx)[:, None] + np.arange(3, dtype=idx)
    present = np.ones((N, K), bool)
    present[:, :3] = (fcol0 >= 0)[:, None]
    if offsets is not None:
        cols[:, 6] = M - 1
    off = offsets if offsets is not None else (None,) * 3
    rows_a = np.stack([_row_values(at1, ax1, off[0]), _row_values(at2, ax2, off[1])], axis=1)  # (N, 2, K)
    keep_a = present[:, None, :] & (rows_a != 0)
    rows_c = _row_values(ct, cx, off[2])
    keep_c = present & (rows_c != 0) if offsets is not None else present
    A = _csr(rows_a, np.broadcast_to(cols[:, None, :], (N, 2, K)), keep_a, M)  # rows 2p, 2p + 1
    C = _csr(rows_c, cols, keep_c, M)
    return A, C


def _row_values(t_coef: np.ndarray, x_coef: np.ndarray, offset: np.ndarray | None) -> np.ndarray:
    """(N, K) coefficients of one row per observation: frame (3), point (3) and (rig scale) lambda."""
    return np.concatenate([t_coef, x_coef] + ([] if offset is None else [offset[:, None]]), axis=1)


def _csr(values: np.ndarray, cols: np.ndarray, keep: np.ndarray, num_cols: int) -> sp.csr_matrix:
    """The CSR matrix of the entries ``values`` at columns ``cols`` where ``keep`` (all three (..., K)).

    Each (K,) slice is one row, the rows in C order.
    """
    per_row = keep.reshape(-1, keep.shape[-1]).sum(axis=1)
    indptr = np.zeros(len(per_row) + 1, dtype=cols.dtype)
    np.cumsum(per_row, out=indptr[1:])
    return sp.csr_matrix((values[keep], cols[keep], indptr), shape=(len(per_row), num_cols))
