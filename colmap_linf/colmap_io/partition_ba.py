"""The final pass of partitioned cleaning: a positions-only bundle adjustment (pycolmap).

After the clusters' estimates are merged, one bundle adjustment over the kept
observations of the whole model puts every frame and point into one
consistent frame: rotations, intrinsics and rig calibrations stay constant,
frame translations and 3D points are refined (squared loss: the outliers are
already gone). Points kept out of the LP (``constant_points``) stay where
they are.
"""

from __future__ import annotations

import numpy as np

from ..log import capture_native_output, logger
from ..scene import Scene
from .adapter import apply_solution
from .refine import ba_options


def refine_positions(rec, scene: Scene, frame_translations: np.ndarray, points: np.ndarray,
                     remove_obs: np.ndarray, remove_points: np.ndarray, constant_points: np.ndarray | None = None,
                     max_iterations: int = 100, quiet: bool = True):
    """Positions-only BA of ``rec`` with the given estimate and removals.

    Returns ``(frame_translations (F, 3), points (P, 3), summary dict)`` in the
    scene's order (removed points keep their input value). The gauge: the
    most observed frame's pose is constant and one coordinate of a second
    frame's translation too (pycolmap's TWO_CAMS_FROM_WORLD gauge); the
    caller realigns the result to the input centres.
    """
    import pycolmap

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
    return t, X, info
