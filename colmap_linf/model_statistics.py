"""Statistics of a model for ``colmap-linf inspect`` (plain numpy over the Scene).

Everything is recomputed from the poses, points and 2D observations: the
reprojection errors with the full camera model (not COLMAP's cached
``Point3D.error``), the depths, the track lengths, the triangulation angles.
The counts the Scene does not hold (unregistered images, cameras, rigs) come
from :func:`colmap_linf.colmap_io.model_view.model_facts`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import progress
from .scene import Scene

PERCENTILES = (5, 25, 50, 75, 95, 99)


@dataclass
class InspectOptions:
    """Thresholds of the warnings; every field has a default."""

    min_triangulation_angle: float = 0.5  # degrees; points below get a warning (as in clean)
    min_image_observations: int = 15  # registered images with fewer observations get a warning
    max_listed: int = 10  # names listed per warning


def distribution(values: np.ndarray) -> dict:
    """count, min, mean, max and the PERCENTILES of the finite values."""
    v = np.asarray(values, float)
    v = v[np.isfinite(v)]
    if len(v) == 0:
        return {"count": 0}
    out = {"count": int(len(v)), "min": float(v.min()), "mean": float(v.mean()), "max": float(v.max())}
    out.update({f"p{q}": float(x) for q, x in zip(PERCENTILES, np.percentile(v, PERCENTILES))})
    return out


def scene_statistics(scene: Scene, errors_px: np.ndarray, image_names: list[str],
                     options: InspectOptions | None = None) -> dict:
    """Observation, track, error and geometry statistics and the warnings worth a look."""
    o = options or InspectOptions()
    with progress.stage("computing statistics"):
        _, depth = scene.normalized_residuals()
        behind = ~(depth > 0)
        tracks = scene.track_lengths()
        angles = np.degrees(scene.triangulation_angles())
        per_image = np.bincount(scene.obs_image, minlength=scene.num_images)
    behind_points = np.unique(scene.obs_point[behind])
    narrow = angles < o.min_triangulation_angle
    few = np.nonzero(per_image < o.min_image_observations)[0]
    warnings = []
    if behind.any():
        warnings.append({"kind": "behind_camera", "observations": int(behind.sum()),
                         "points": int(len(behind_points)),
                         "message": f"{int(behind.sum())} observations of {len(behind_points)} points lie "
                                    "behind their camera"})
    if narrow.any():
        warnings.append({"kind": "small_triangulation_angle", "points": int(narrow.sum()),
                         "threshold_deg": o.min_triangulation_angle,
                         "message": f"{int(narrow.sum())} points have a triangulation angle below "
                                    f"{o.min_triangulation_angle:g} deg (poorly constrained depth)"})
    if len(few):
        names = [image_names[k] for k in few[: o.max_listed]]
        warnings.append({"kind": "few_observations", "images": int(len(few)),
                         "threshold": o.min_image_observations, "names": names,
                         "message": f"{len(few)} registered images have fewer than {o.min_image_observations} "
                                    f"observations: {', '.join(names)}{' ...' if len(few) > len(names) else ''}"})
    return {
        "observations": int(scene.num_observations),
        "points_observed": int(scene.num_points),
        "track_length": distribution(tracks),
        "observations_per_image": distribution(per_image),
        "reprojection_error_px": distribution(errors_px[~behind]),
        "triangulation_angle_deg": distribution(angles),
        "behind_camera": {"observations": int(behind.sum()), "points": int(len(behind_points))},
        "small_triangulation_angle_points": int(narrow.sum()),
        "images_with_few_observations": int(len(few)),
        "warnings": warnings,
    }


def inspect_model(path, options: InspectOptions | None = None, quiet_colmap: bool = True) -> dict:
    """Read the model folder ``path`` and return every figure of ``inspect`` as a JSON-ready dict."""
    from . import colmap_io
    from .colmap_io.model_view import image_names, model_facts

    with progress.stage("reading model"):
        rec = colmap_io.read_reconstruction(path, quiet=quiet_colmap)
    facts = model_facts(rec)
    if facts["images"]["registered"] == 0 or facts["observations_total"] == 0:
        stats = {"observations": 0, "points_observed": 0}
        warnings = [{"kind": "empty", "message": "the model has no registered images" if
                     facts["images"]["registered"] == 0 else "no 3D point is observed in a registered image"}]
    else:
        scene = colmap_io.scene_from_reconstruction(rec)
        with progress.stage("reprojection errors"):
            errors = colmap_io.pixel_errors(rec, scene)
        stats = scene_statistics(scene, errors, image_names(rec, scene.image_ids), options)
        warnings = stats.pop("warnings")
    if facts["images"]["unregistered"]:
        n = facts["images"]["unregistered"]
        warnings.append({"kind": "unregistered_images", "images": n,
                         "message": f"{n} images are not registered (no pose)"})
    models: dict[str, int] = {}
    for cam in facts["cameras"]:
        models[cam["model"]] = models.get(cam["model"], 0) + 1
    return {"model": str(path), **facts, "camera_models": models, **stats, "warnings": warnings}
