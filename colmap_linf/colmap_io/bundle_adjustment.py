"""Every bundle adjustment of the pipeline, with pycolmap, on copies of the reconstruction.

The caller's reconstruction is never touched. Three services:

* :func:`bundle_adjust` - a full least-squares BA of a cleaned model, the
  ``--refine`` step (rotations, translations, points; intrinsics optional).
  pycolmap's ``bundle_adjustment`` does not keep the gauge of its input (on
  drone_indoor_tello the scene came back 3.7x larger and shifted), so the
  result is moved back onto the input's camera centres by a similarity
  (:func:`align_back`); ``tests/test_decision.py`` checks the centres.
* :class:`MovedMeasurementBA` and :func:`make_ba_x_step` - the x-step of
  Algorithm 1 of Eriksson & Isaksson ("Pseudoconvex Proximal Splitting for
  L-infinity Problems in Multiview Geometry", CVPR 2014): a working copy of
  the reconstruction whose 2D measurements are overwritten with the moved
  measurements ``u_hat = u + T - b`` (eq. 32, in pixels), then a few
  iterations of BA with the rotations and the intrinsics held constant
  (``constant_rig_from_world_rotation``), reading back the frame translations
  and the points.
* :func:`refine_positions` - the final pass of partitioned cleaning: after
  the clusters' estimates are merged, one positions-only BA over the kept
  observations of the whole model puts every frame and point into one
  consistent frame (rotations, intrinsics and rig calibrations constant,
  squared loss: the outliers are already gone).

pycolmap exposes no array view of ``Image.points2D``: writing the moved
measurements is one attribute assignment per observation through references
collected once (about 0.6 microseconds each, 30 ms for 45k observations); this
is the same pycolmap boundary as the unpacking in :mod:`.adapter`.
"""

from __future__ import annotations

import time
from typing import NamedTuple

import numpy as np

from ..log import capture_native_output, logger
from ..scene import Scene
from .adapter import apply_solution, image_centers_by_id
from .native import get_pycolmap


def ba_options(refine_intrinsics: bool = False, constant_rotation: bool = False, max_iterations: int = 100,
               threads: int = -1):
    """pycolmap.BundleAdjustmentOptions for a plain (trivial-loss) BA."""
    pycolmap = get_pycolmap()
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


def align_back(rec, reference_centers: dict) -> dict:
    """Move ``rec`` (in place) by the similarity that best maps its camera centres onto ``reference_centers``.

    BA with free poses leaves translation, rotation and scale of the whole
    scene undetermined up to its gauge choice; this puts the result back into
    the reference's frame. Returns the similarity's figures.
    """
    pycolmap = get_pycolmap()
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
    pycolmap = get_pycolmap()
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


class MovedMeasurementBA:
    """The pycolmap x-step of ``prox``: BA with fixed rotations and intrinsics on moved measurements.

    Built once per (sub)problem from the reconstruction and the :class:`Scene`
    the residual model was built from. The working copy keeps only the
    scene's points and frames (other points are deleted, other frames
    deregistered), so BA sees exactly the observations of the problem.
    ``__call__(moved_xy, frame_translations, points)`` writes ``moved_xy``
    (N, 2 pixels, scene order) into the copy, sets the current translations
    and points, runs ``iterations`` Ceres iterations with
    ``constant_rig_from_world_rotation`` and constant intrinsics (``refine_poses=False``: constant poses, the
    points only), and returns
    the new ``(frame_translations (F, 3), points (P, 3))``. pycolmap fixes the
    gauge of that BA itself; the caller re-expresses the result in its own
    gauge (the L-inf objective is invariant to translation and scale).
    """

    def __init__(self, rec, scene: Scene, iterations: int = 1, quiet: bool = True, threads: int = 1,
                 refine_poses: bool = True):
        pycolmap = get_pycolmap()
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
        self.options.refine_rig_from_world = bool(refine_poses)  # False: the points only (every pose fixed)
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

    ``theta`` lives in the model's gauge (``ResidualModel.theta_input``): with a free frame, frame ``ref`` at
    the origin (``problem.residuals.input_theta``), and the BA result is moved back into that gauge (the
    reference frame's new centre becomes the origin), which the L-inf objective does not see; with every frame
    fixed (``--fix-cameras``), the input's world frame, and the BA moves the points only. The moved
    measurements are ``xy + target`` (eq. 32 with ``target = T - b``, pixels).
    """
    layout, fixed_t = model.layout, model.fixed_translations
    if layout.free_frames.size == 0:  # every pose fixed: a triangulation of the moved measurements
        ba = MovedMeasurementBA(rec, scene, iterations=iterations, quiet=quiet, refine_poses=False)

        def x_step_points(target: np.ndarray, theta: np.ndarray) -> np.ndarray:
            _, X = layout.split(theta, fixed_t)
            _, X_new = ba(scene.obs_xy + target, fixed_t, X)
            return layout.join(fixed_t, X_new)

        x_step_points.ba = ba
        return x_step_points
    ba = MovedMeasurementBA(rec, scene, iterations=iterations, quiet=quiet)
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


class RefinedPositions(NamedTuple):
    """What :func:`refine_positions` returns, in the scene's order."""

    frame_translations: np.ndarray  # (F, 3) rig_from_world translations in the BA's gauge
    points: np.ndarray  # (P, 3); removed points keep their input value
    info: dict  # the BA's summary: termination, usable, costs, iterations, residuals


def refine_positions(rec, scene: Scene, frame_translations: np.ndarray, points: np.ndarray,
                     remove_obs: np.ndarray, remove_points: np.ndarray, constant_points: np.ndarray | None = None,
                     max_iterations: int = 100, quiet: bool = True):
    """Positions-only BA of ``rec`` with the given estimate and removals.

    Returns :class:`RefinedPositions` in the scene's order (removed points keep
    their input value). The gauge: the
    most observed frame's pose is constant and one coordinate of a second
    frame's translation too (pycolmap's TWO_CAMS_FROM_WORLD gauge); the
    caller realigns the result to the input centres.
    """
    pycolmap = get_pycolmap()
    work = apply_solution(rec, scene, frame_translations, points, remove_obs, remove_points)
    options = ba_options(constant_rotation=True, max_iterations=max_iterations)
    config = pycolmap.BundleAdjustmentConfig()
    kept_images = np.unique(scene.obs_image[~remove_obs])
    for k in kept_images:
        config.add_image(int(scene.image_ids[k]))
    if constant_points is not None:
        for k in np.nonzero(constant_points & ~remove_points)[0]:
            config.add_constant_point(int(scene.point_ids[k]))
    config.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    with capture_native_output(quiet):
        adjuster = pycolmap.create_default_bundle_adjuster(options, config, work)
        summary = adjuster.solve()
    t = np.array([work.frames[int(f)].rig_from_world.translation for f in scene.frame_ids], float).reshape(-1, 3)
    X = points.copy()
    alive = np.nonzero(~remove_points)[0]
    X[alive] = np.array([work.points3D[int(scene.point_ids[k])].xyz for k in alive], float).reshape(-1, 3)
    ceres = summary.ceres_summary
    info = {"termination": str(summary.termination_type).split(".")[-1], "usable": bool(summary.is_solution_usable()),
            "initial_cost": float(ceres.initial_cost), "final_cost": float(ceres.final_cost),
            "iterations": int(ceres.num_successful_steps + ceres.num_unsuccessful_steps),
            "residuals": int(summary.num_residuals)}
    logger.debug("final bundle adjustment: %s", info)
    return RefinedPositions(t, X, info)
