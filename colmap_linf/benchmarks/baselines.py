"""COLMAP-side baselines for the benchmarks: COLMAP's own filter and GLOMAP's global positioning.

* :func:`colmap_filter`: what a COLMAP user runs on a model: bundle adjustment
  (default options), then ``ObservationManager.filter_all_points3D(4 px, 1.5
  deg)`` (COLMAP's mapper defaults) and removal of points with tracks shorter
  than two.
* :func:`glomap_positioning`: pycolmap 4.2's ``run_global_positioning``
  (GLOMAP's point-to-camera positioning with the input rotations, GLOMAP's
  defaults: tracks of >= 3 views, random initialisation), 2-view tracks
  triangulated from the new poses, then bundle adjustment and the same
  filter, then a similarity back to the input frame (the positioner picks its
  own gauge).

Both work on a copy; both return the new reconstruction and the (image_id,
point2D_idx) pairs that are no longer observations of a 3D point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..colmap_io import get_pycolmap, scene_from_reconstruction
from ..log import capture_native_output


@dataclass
class BaselineResult:
    reconstruction: object
    removed: np.ndarray  # (K, 2) image_id, point2D_idx of observations no longer in a track
    seconds: float
    info: dict = field(default_factory=dict)


def observation_pairs(rec) -> np.ndarray:
    """(N, 2) image_id, point2D_idx of every track element (loop per point: the pycolmap boundary)."""
    out = [np.array([(e.image_id, e.point2D_idx) for e in p.track.elements], dtype=np.int64)
           for p in rec.points3D.values()]
    return np.concatenate(out) if out else np.zeros((0, 2), np.int64)


def _removed(before: np.ndarray, after: np.ndarray) -> np.ndarray:
    kb = before[:, 0] * 10_000_000 + before[:, 1]
    ka = after[:, 0] * 10_000_000 + after[:, 1]
    return before[~np.isin(kb, ka)]


def _bundle_adjust(rec, max_iterations: int = 100) -> None:
    pycolmap = get_pycolmap()
    opts = pycolmap.BundleAdjustmentOptions()
    if hasattr(opts, "ceres"):
        opts.ceres.solver_options.max_num_iterations = max_iterations
    pycolmap.bundle_adjustment(rec, opts)


def _filter(rec, max_reproj_px: float, min_tri_angle_deg: float, min_track_length: int) -> int:
    pycolmap = get_pycolmap()
    obs = pycolmap.ObservationManager(rec)
    n = obs.filter_all_points3D(max_reproj_px, min_tri_angle_deg)
    n += obs.filter_points3D_with_short_tracks(min_track_length)
    return int(n)


def colmap_filter(rec, max_reproj_px: float = 4.0, min_tri_angle_deg: float = 1.5, min_track_length: int = 2,
                  quiet: bool = True) -> BaselineResult:
    """Bundle adjustment, then COLMAP's point filter and short-track removal."""
    pycolmap = get_pycolmap()
    before = observation_pairs(rec)
    t0 = time.perf_counter()
    out = pycolmap.Reconstruction(rec)
    with capture_native_output(quiet):
        _bundle_adjust(out)
        n = _filter(out, max_reproj_px, min_tri_angle_deg, min_track_length)
    seconds = time.perf_counter() - t0
    return BaselineResult(out, _removed(before, observation_pairs(out)), seconds, {"filtered": n})


def glomap_available() -> bool:
    try:
        pycolmap = get_pycolmap()
    except ImportError:
        return False
    return all(hasattr(pycolmap, n) for n in ("run_global_positioning", "GlobalPositionerOptions", "PoseGraph"))


# GLOMAP's track establishment keeps tracks of at least this many views
# (GlobalMapperOptions.track_min_num_views_per_track, also the positioner's
# min_num_view_per_track default); shorter tracks are triangulated afterwards.
GLOMAP_MIN_VIEWS = 3


def umeyama(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares similarity dst ~ s R src + t (Umeyama 1991): (s, R, t)."""
    src, dst = np.asarray(src, float), np.asarray(dst, float)
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    var = np.mean(np.sum(a * a, axis=1))
    u, d, vt = np.linalg.svd(b.T @ a / len(src))
    e = np.ones(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        e[2] = -1.0
    R = u @ np.diag(e) @ vt
    s = float(np.sum(d * e) / var) if var > 0 else 1.0
    return s, R, md - s * R @ ms


def _track_views(scene) -> np.ndarray:
    """(P,) number of distinct images observing each point."""
    u = np.unique(scene.obs_point * (scene.num_images + 1) + scene.obs_image)
    return np.bincount(u // (scene.num_images + 1), minlength=scene.num_points)


def _triangulate_short_tracks(rec, min_views: int) -> int:
    """Re-triangulate points seen in fewer than ``min_views`` images from the current poses.

    The positioner leaves those points where the input had them, i.e. in the
    input's gauge, not the new one; GLOMAP never has them at that stage (its
    tracks need three views) and triangulates all points again at the end.
    Linear least squares on the rays (sum of squared distances to the rays).
    """
    sc = scene_from_reconstruction(rec)
    sel = np.nonzero(_track_views(sc) < min_views)[0]
    if len(sel) == 0:
        return 0
    R, C = sc.image_rotations(), sc.image_centers()
    ray = np.concatenate([sc.obs_uv, np.ones((sc.num_observations, 1))], axis=1)
    d = np.einsum("nba,nb->na", R[sc.obs_image], ray)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
    A = np.zeros((sc.num_points, 3, 3))
    b = np.zeros((sc.num_points, 3))
    np.add.at(A, sc.obs_point, P)
    np.add.at(b, sc.obs_point, np.einsum("nab,nb->na", P, C[sc.obs_image]))
    X = np.linalg.solve(A[sel] + 1e-12 * np.eye(3), b[sel][..., None])[..., 0]
    for k, x in zip(sel.tolist(), X):  # the pycolmap boundary: only the short-track points
        rec.points3D[int(sc.point_ids[k])].xyz = x
    return int(len(sel))


def _unconstrained_images(rec, min_views: int) -> list[int]:
    """Registered images that see no point of a track with ``min_views`` views (the positioner cannot place them)."""
    sc = scene_from_reconstruction(rec)
    seen = np.zeros(sc.num_images, bool)
    seen[sc.obs_image[(_track_views(sc) >= min_views)[sc.obs_point]]] = True
    return sc.image_ids[~seen].tolist()


def _aligned_centre_error(rec, ref_centers: dict) -> float:
    """Largest camera-centre distance to ``ref_centers`` after the best similarity, over the scene radius."""
    ids = sorted(i for i in rec.reg_image_ids() if i in ref_centers)
    if len(ids) < 3:
        return float("nan")
    src = np.array([rec.images[i].projection_center() for i in ids])
    dst = np.array([ref_centers[i] for i in ids])
    s, R, t = umeyama(src, dst)
    radius = np.mean(np.linalg.norm(dst - dst.mean(axis=0), axis=1))
    return float(np.max(np.linalg.norm(s * src @ R.T + t - dst, axis=1)) / radius)


def _similarity_to(rec, ref_centers: dict):
    """The ``pycolmap.Sim3d`` that maps the camera centres of ``rec`` onto ``ref_centers`` (None: < 3 common images).

    ``pycolmap.estimate_sim3d`` where pycolmap has it, else :func:`umeyama`.
    """
    pycolmap = get_pycolmap()
    ids = sorted(i for i in rec.reg_image_ids() if i in ref_centers)
    src = np.array([rec.images[i].projection_center() for i in ids])
    dst = np.array([ref_centers[i] for i in ids])
    sim = None
    if len(ids) >= 3:
        if hasattr(pycolmap, "estimate_sim3d"):
            sim = pycolmap.estimate_sim3d(src, dst)
        if sim is None:
            s, R, t = umeyama(src, dst)
            sim = pycolmap.Sim3d(np.hstack([s * R, t[:, None]]))
    return sim


def glomap_positioning(rec, max_reproj_px: float = 4.0, min_tri_angle_deg: float = 1.5, min_track_length: int = 2,
                       seed: int = 0, quiet: bool = True) -> BaselineResult:
    """GLOMAP global positioning from the input rotations, BA, filter, similarity back to the input frame.

    As GLOMAP's mapper calls it (``GlobalMapper::GlobalPositioning``): the
    positioner gets the tracks of at least three views (random initial
    centres and points, CPU, seeded); the remaining 2-view tracks, which the
    positioner leaves at their input coordinates (another gauge), are
    triangulated from the new poses before bundle adjustment, as GLOMAP's
    retriangulation would. The scene is normalized, bundle adjusted, filtered
    like :func:`colmap_filter`, then mapped back onto the input camera centres
    by a similarity (``pycolmap.estimate_sim3d`` or :func:`umeyama`).
    GLOMAP's own angular post-positioning filter and its iterative BA are not
    run: the filter is COLMAP's, as in :func:`colmap_filter`. If an image
    sees no track of three views, every track goes to the positioner
    (``min_views`` 2); images it still cannot place (no observation) are
    counted in ``unconstrained_images`` and keep their input centres.

    ``info``: ``positioning_ok``, ``error`` (GLOMAP's failure, when it fails:
    then nothing is removed and the input copy is returned), ``aligned``,
    ``registered``, ``filtered``, ``retriangulated``, ``min_views``,
    ``positioning_centre_error`` (right after the positioner: largest centre
    distance to the input's after a similarity, over the scene radius).
    """
    pycolmap = get_pycolmap()
    before = observation_pairs(rec)
    ref_centers = {i: rec.images[i].projection_center() for i in rec.reg_image_ids()}
    t0 = time.perf_counter()
    out = pycolmap.Reconstruction(rec)
    # an image seen only by 2-view tracks would keep its input centre: then position with every track
    min_views = GLOMAP_MIN_VIEWS if not _unconstrained_images(rec, GLOMAP_MIN_VIEWS) else 2
    unplaced = _unconstrained_images(rec, min_views) if min_views < GLOMAP_MIN_VIEWS else []
    opts = pycolmap.GlobalPositionerOptions()
    opts.random_seed = int(seed)
    opts.use_gpu = False
    opts.min_num_view_per_track = min_views
    graph = pycolmap.PoseGraph()  # only read for its valid edges (more constrained frames); the tracks suffice
    info = {"min_views": min_views, "unconstrained_images": len(unplaced)}
    with capture_native_output(quiet):
        try:
            ok = bool(pycolmap.run_global_positioning(opts, graph, out))
            err = None if ok else "run_global_positioning returned False (no usable Ceres solution)"
        except Exception as e:  # a THROW_CHECK in GLOMAP
            ok, err = False, f"{type(e).__name__}: {e}"
        if ok:
            info["positioning_centre_error"] = _aligned_centre_error(out, ref_centers)
            info["retriangulated"] = _triangulate_short_tracks(out, min_views)
            out.normalize()
            _bundle_adjust(out)
            info["filtered"] = _filter(out, max_reproj_px, min_tri_angle_deg, min_track_length)
    if not ok:
        seconds = time.perf_counter() - t0
        return BaselineResult(pycolmap.Reconstruction(rec), np.zeros((0, 2), np.int64), seconds,
                              {**info, "positioning_ok": False, "error": err, "aligned": False,
                               "registered": int(rec.num_reg_images())})
    sim = _similarity_to(out, ref_centers)
    if sim is not None:
        out.transform(sim)
    seconds = time.perf_counter() - t0
    return BaselineResult(out, _removed(before, observation_pairs(out)), seconds,
                          {**info, "positioning_ok": True, "aligned": sim is not None,
                           "registered": int(out.num_reg_images())})


def default_bundle_adjustment(rec, quiet: bool = True) -> None:
    """pycolmap's default bundle adjustment, in place (the detection benchmark's protocol P2)."""
    with capture_native_output(quiet):
        _bundle_adjust(rec)
