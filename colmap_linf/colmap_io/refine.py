"""Bundle adjustment with pycolmap: the ``--refine`` step and the x-step of ``prox``.

Two services, both on copies (the caller's reconstruction is never touched):

* :func:`bundle_adjust` - a full least-squares BA of a cleaned model
  (rotations, translations, points; intrinsics optional). pycolmap's
  ``bundle_adjustment`` does not keep the gauge of its input (on
  drone_indoor_tello the scene came back 3.7x larger and shifted), so the
  result is moved back onto the input's camera centres by a similarity
  (:func:`align_back`); ``tests/test_decision.py`` checks the centres.
* :class:`MovedMeasurementBA` - the x-step of Algorithm 1 of Eriksson &
  Isaksson (002_...): a working copy of the reconstruction whose 2D
  measurements are overwritten with the moved measurements ``u_hat = u + T - b``
  (eq. 32, in pixels), then a few iterations of BA with the rotations and the
  intrinsics held constant (``constant_rig_from_world_rotation``), reading back
  the frame translations and the points.

pycolmap exposes no array view of ``Image.points2D``: writing the moved
measurements is one attribute assignment per observation through references
collected once (about 0.6 microseconds each, 30 ms for 45k observations); this
is the same pycolmap boundary as the unpacking in :mod:`.adapter`.
"""

from __future__ import annotations

import time

import numpy as np

from ..log import capture_native_output
from ..scene import Scene


def _pycolmap():
    import pycolmap

    return pycolmap


def ba_options(refine_intrinsics: bool = False, constant_rotation: bool = False, max_iterations: int = 100,
               threads: int = -1):
    """pycolmap.BundleAdjustmentOptions for a plain (trivial-loss) BA."""
    pycolmap = _pycolmap()
    o = pycolmap.BundleAdjustmentOptions()
    o.print_summary = False
    o.refine_focal_length = bool(refine_intrinsics)
    o.refine_extra_params = bool(refine_intrinsics)
    o.refine_principal_point = False
    o.refine_sensor_from_rig = False
    o.constant_rig_from_world_rotation = bool(constant_rotation)
    o.ceres.solver_options.max_num_iterations = int(max_iterations)
    o.ceres.solver_options.num_threads = int(threads)
    return o


def similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """(s, R, t) minimising sum ||s R src + t - dst||^2 (Umeyama, no reflection); (M, 3) each."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    var = float(np.sum(a * a))
    if var <= 1e-300:
        return 1.0, np.eye(3), md - ms
    U, S, Vt = np.linalg.svd(b.T @ a)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = U @ D @ Vt
    s = float(np.sum(S * np.diag(D))) / var
    return s, R, md - s * R @ ms


def image_centers_by_id(rec) -> dict:
    """image_id -> camera centre of every registered image (one per image)."""
    return {int(i): np.asarray(rec.images[i].projection_center(), float) for i in rec.reg_image_ids()}


def align_back(rec, reference_centers: dict) -> dict:
    """Move ``rec`` (in place) by the similarity that best maps its camera centres onto ``reference_centers``.

    BA with free poses leaves translation, rotation and scale of the whole
    scene undetermined up to its gauge choice; this puts the result back into
    the reference's frame. Returns the similarity's figures.
    """
    pycolmap = _pycolmap()
    now = image_centers_by_id(rec)
    ids = sorted(set(now) & set(reference_centers))
    if len(ids) < 3:
        return {"aligned": False, "why": "fewer than three common images"}
    src = np.array([now[i] for i in ids])
    dst = np.array([reference_centers[i] for i in ids])
    s, R, t = similarity(src, dst)
    rec.transform(pycolmap.Sim3d(s, pycolmap.Rotation3d(R), t))
    return {"aligned": True, "scale": s, "rotation_deg": float(np.degrees(np.arccos(
        np.clip((np.trace(R) - 1) / 2, -1, 1)))), "translation": float(np.linalg.norm(t))}


def bundle_adjust(rec, refine_intrinsics: bool = False, max_iterations: int = 100, quiet: bool = True):
    """A bundle-adjusted copy of ``rec`` and a dict of figures.

    Refines rotations, translations and points (and focal length + distortion
    with ``refine_intrinsics``), then moves the result back into the input's
    frame by the similarity of the camera centres (:func:`align_back`): the
    BA's gauge is not the input's (on drone_indoor_tello it came back 3.7x
    larger and shifted).
    """
    pycolmap = _pycolmap()
    out = pycolmap.Reconstruction(rec)
    ref = image_centers_by_id(rec)
    opts = ba_options(refine_intrinsics=refine_intrinsics, max_iterations=max_iterations)
    obs_before = out.compute_num_observations()
    t0 = time.perf_counter()
    with capture_native_output(quiet):
        pycolmap.bundle_adjustment(out, opts)
    alignment = align_back(out, ref)
    info = {"seconds": time.perf_counter() - t0,
            "observations_dropped_by_ba": int(obs_before - out.compute_num_observations()),
            "alignment": alignment}
    return out, info


def pixel_residual_vectors(rec, scene: Scene, frame_translations=None, points=None) -> np.ndarray:
    """(N, 2) pixel residuals ``xy - project(X)`` with the full camera model; inf behind the camera."""
    xc = scene.camera_points(frame_translations, points)
    res = np.full((scene.num_observations, 2), np.inf)
    obs_cam = scene.image_camera_ids[scene.obs_image]
    for cam_id in np.unique(obs_cam):  # one per camera
        sel = np.nonzero(obs_cam == cam_id)[0]
        with np.errstate(all="ignore"):
            proj = rec.cameras[int(cam_id)].img_from_cam(xc[sel])
        r = scene.obs_xy[sel] - proj
        r[~np.all(np.isfinite(r), axis=1) | (xc[sel, 2] <= 0)] = np.inf
        res[sel] = r
    return res


class MovedMeasurementBA:
    """The pycolmap x-step of ``prox``: BA with fixed rotations and intrinsics on moved measurements.

    Built once per (sub)problem from the reconstruction and the :class:`Scene`
    the residual model was built from. The working copy keeps only the
    scene's points and frames (other points are deleted, other frames
    deregistered), so BA sees exactly the observations of the problem.
    ``__call__(moved_xy, frame_translations, points)`` writes ``moved_xy``
    (N, 2 pixels, scene order) into the copy, sets the current translations
    and points, runs ``iterations`` Ceres iterations with
    ``constant_rig_from_world_rotation`` and constant intrinsics, and returns
    the new ``(frame_translations (F, 3), points (P, 3))``. pycolmap fixes the
    gauge of that BA itself; the caller re-expresses the result in its own
    gauge (the L-inf objective is invariant to translation and scale).
    """

    def __init__(self, rec, scene: Scene, iterations: int = 1, quiet: bool = True, threads: int = 1):
        pycolmap = _pycolmap()
        self.pycolmap = pycolmap
        self.scene = scene
        self.quiet = quiet
        self.work = pycolmap.Reconstruction(rec)
        keep_points = set(scene.point_ids.tolist())
        for pid in list(self.work.point3D_ids()):  # one per point
            if pid not in keep_points:
                self.work.delete_point3D(pid)
        keep_frames = set(scene.frame_ids.tolist())
        for fid in list(self.work.reg_frame_ids()):  # one per frame
            if fid not in keep_frames:
                self.work.deregister_frame(fid)
        self.options = ba_options(constant_rotation=True, max_iterations=iterations, threads=threads)
        # live references to the observed 2D points, the 3D points and the frames, in scene order
        self._p2d = [None] * scene.num_observations
        for k, image_id in enumerate(scene.image_ids.tolist()):  # one per image
            pts = self.work.images[image_id].points2D
            sel = np.nonzero(scene.obs_image == k)[0]
            for i, j in zip(sel.tolist(), scene.obs_point2D_idx[sel].tolist()):
                self._p2d[i] = pts[j]
        self._p3d = [self.work.points3D[int(p)] for p in scene.point_ids]
        self._frames = [self.work.frames[int(f)] for f in scene.frame_ids]
        self.calls = 0
        self.seconds = 0.0

    def set_state(self, frame_translations: np.ndarray, points: np.ndarray) -> None:
        Rigid3d = self.pycolmap.Rigid3d
        for fr, t in zip(self._frames, frame_translations):  # one per frame
            fr.rig_from_world = Rigid3d(fr.rig_from_world.rotation, t)
        for p, x in zip(self._p3d, points):  # one per point
            p.xyz = x

    def get_state(self) -> tuple[np.ndarray, np.ndarray]:
        t = np.array([fr.rig_from_world.translation for fr in self._frames], float).reshape(-1, 3)
        X = np.array([p.xyz for p in self._p3d], float).reshape(-1, 3)
        return t, X

    def __call__(self, moved_xy: np.ndarray, frame_translations: np.ndarray, points: np.ndarray):
        t0 = time.perf_counter()
        for p, xy in zip(self._p2d, moved_xy):  # the pycolmap boundary (module docstring)
            p.xy = xy
        self.set_state(frame_translations, points)
        with capture_native_output(self.quiet):
            self.pycolmap.bundle_adjustment(self.work, self.options)
        self.calls += 1
        self.seconds += time.perf_counter() - t0
        return self.get_state()


def make_ba_x_step(rec, scene: Scene, model, ref: int, iterations: int = 1, quiet: bool = True):
    """The ``prox`` x-step as ``x_step(target_px (N, 2), theta) -> theta`` for a residual model of ``scene``.

    ``theta`` lives in the model's gauge (frame ``ref`` at the origin, see
    ``estimators.proximal_splitting.input_theta``); the moved measurements are
    ``xy + target`` (eq. 32 with ``target = T - b``, pixels). The BA result
    is moved back into that gauge (the reference frame's new centre becomes
    the origin), which the L-inf objective does not see.
    """
    ba = MovedMeasurementBA(rec, scene, iterations=iterations, quiet=quiet)
    layout, fixed_t = model.layout, model.fixed_translations
    R = scene.frame_rotations
    c_in = scene.frame_centers()[ref]

    def x_step(target: np.ndarray, theta: np.ndarray) -> np.ndarray:
        t, X = layout.split(theta, fixed_t)
        # model gauge -> the input's world frame (shift by the input reference centre)
        t_w = t - np.einsum("fab,b->fa", R, c_in)
        t_new, X_new = ba(scene.obs_xy + target, t_w, X + c_in)
        c = -R[ref].T @ t_new[ref]
        return layout.join(t_new + np.einsum("fab,b->fa", R, c), X_new - c)

    x_step.ba = ba
    return x_step
