"""COLMAP-side baselines for the benchmarks: COLMAP's own filter and GLOMAP's global positioning.

* :func:`colmap_filter`: what a COLMAP user runs on a model: bundle adjustment
  (default options), then ``ObservationManager.filter_all_points3D(4 px, 1.5
  deg)`` (COLMAP's mapper defaults) and removal of points with tracks shorter
  than two.
* :func:`glomap_positioning`: pycolmap 4.2's ``run_global_positioning``
  (GLOMAP's point-to-camera positioning with the input rotations, default
  options, random initialisation), then bundle adjustment and the same
  filter, then a similarity back to the input frame (the positioner picks its
  own gauge).

Both work on a copy; both return the new reconstruction and the (image_id,
point2D_idx) pairs that are no longer observations of a 3D point.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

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
    import pycolmap

    opts = pycolmap.BundleAdjustmentOptions()
    if hasattr(opts, "ceres"):
        opts.ceres.solver_options.max_num_iterations = max_iterations
    pycolmap.bundle_adjustment(rec, opts)


def _filter(rec, max_reproj_px: float, min_tri_angle_deg: float, min_track_length: int) -> int:
    import pycolmap

    obs = pycolmap.ObservationManager(rec)
    n = obs.filter_all_points3D(max_reproj_px, min_tri_angle_deg)
    n += obs.filter_points3D_with_short_tracks(min_track_length)
    return int(n)


def colmap_filter(rec, max_reproj_px: float = 4.0, min_tri_angle_deg: float = 1.5, min_track_length: int = 2,
                  quiet: bool = True) -> BaselineResult:
    """Bundle adjustment, then COLMAP's point filter and short-track removal."""
    import pycolmap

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
        import pycolmap
    except ImportError:
        return False
    return all(hasattr(pycolmap, n) for n in ("run_global_positioning", "GlobalPositionerOptions", "PoseGraph"))


def glomap_positioning(rec, max_reproj_px: float = 4.0, min_tri_angle_deg: float = 1.5, min_track_length: int = 2,
                       seed: int = 0, quiet: bool = True) -> BaselineResult:
    """GLOMAP global positioning from the input rotations, BA, filter, similarity back to the input frame."""
    import pycolmap

    before = observation_pairs(rec)
    ref_centers = {i: rec.images[i].projection_center() for i in rec.reg_image_ids()}
    t0 = time.perf_counter()
    out = pycolmap.Reconstruction(rec)
    opts = pycolmap.GlobalPositionerOptions()
    opts.random_seed = int(seed)
    opts.use_gpu = False
    graph = pycolmap.PoseGraph()
    with capture_native_output(quiet):
        ok = pycolmap.run_global_positioning(opts, graph, out)
        _bundle_adjust(out)
        n = _filter(out, max_reproj_px, min_tri_angle_deg, min_track_length)
    ids = sorted(i for i in out.reg_image_ids() if i in ref_centers)
    src = np.array([out.images[i].projection_center() for i in ids])
    dst = np.array([ref_centers[i] for i in ids])
    sim = pycolmap.estimate_sim3d(src, dst) if hasattr(pycolmap, "estimate_sim3d") else None
    if sim is not None:
        out.transform(sim)
    seconds = time.perf_counter() - t0
    return BaselineResult(out, _removed(before, observation_pairs(out)), seconds,
                          {"filtered": n, "positioning_ok": bool(ok), "aligned": sim is not None,
                           "registered": int(out.num_reg_images())})


def image_centers(rec) -> dict:
    """image_id -> camera centre in world coordinates."""
    return {int(i): np.asarray(rec.images[i].projection_center(), float) for i in rec.reg_image_ids()}


def default_bundle_adjustment(rec, quiet: bool = True) -> None:
    """pycolmap's default bundle adjustment, in place (the detection benchmark's protocol P2)."""
    with capture_native_output(quiet):
        _bundle_adjust(rec)
