"""``--refine``: bundle adjustment of the cleaned model, then the outlier rule once more.

The recipe: run pycolmap bundle adjustment on the inliers (rotations,
translations, points; focal length and distortion too with
``refine_intrinsics``), then move it back onto the input's camera centres
by a similarity (BA's gauge is not the input's), so the model stays in the
input's coordinate frame with the same ids and names. Then re-apply the
outlier rule once at the BA estimate: an observation goes when its pixel
residual (the per-observation norm of the cleaning, L-inf or L1 over the two
coordinates, full camera model) exceeds ``(1 + outlier_factor) * sigma``, or,
with the calibrated threshold (sigma auto), its camera's threshold
``tau_c = (1 + outlier_factor) * sigma_c`` (``tau_px_per_camera``). This
is the ``l1`` estimator's rule ``s_p / depth_p > factor * sigma`` restated for
a fixed estimate: the minimal slack over depth is ``max(|r_p| - sigma, 0)``.
Points left with too short tracks go as well. Figures before and after land
in ``CleanResult.refine``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from .. import colmap_io
from ..colmap_io import pixel_residual_vectors
from ..colmap_io.bundle_adjustment import bundle_adjust
from .options import RemovalReason
from .removal import removed_rows


def _keys(image_ids: np.ndarray, point2D_idx: np.ndarray) -> np.ndarray:
    return image_ids.astype(np.int64) * (1 << 32) + point2D_idx.astype(np.int64)


def _stats(err: np.ndarray) -> dict:
    e = err[np.isfinite(err)]
    if len(e) == 0:
        return {"count": int(len(err)), "mean": float("nan"), "median": float("nan"), "max": float("nan")}
    return {"count": int(len(err)), "mean": float(e.mean()), "median": float(np.median(e)), "max": float(e.max())}


@dataclass
class Refined:
    """What :func:`refine_cleaned` returns."""

    reconstruction: object  # the refined and re-cleaned copy (a new pycolmap.Reconstruction)
    info: dict  # figures before and after (CleanResult.refine)
    removed: np.ndarray  # (K, 3) int64 image_id, point2D_idx, point3D_id of observations removed in this step
    reason: np.ndarray  # (K,) int64 RemovalReason: REFINE_OUTLIER (the rule, or BA's cheirality filter) or
    # SHORT_TRACK (points that lost their track)
    errors_px: np.ndarray  # pixel errors of the kept observations


def refine_cleaned(rec, sigma_px: float, outlier_factor: float = 0.25, norm: str = "inf",
                   min_track_length: int = 2, refine_intrinsics: bool = False, quiet: bool = True,
                   tau_px_per_camera: dict | None = None) -> Refined:
    """BA of ``rec`` (a cleaned model), then one pass of the outlier rule (see the module docstring).

    ``tau_px_per_camera``: camera id -> threshold in pixels (the calibrated per-camera thresholds of sigma
    auto); a camera it does not list, and every camera without it, uses ``(1 + outlier_factor) * sigma_px``.
    """
    t0 = time.perf_counter()
    scene0 = colmap_io.scene_from_reconstruction(rec)
    err0 = colmap_io.pixel_errors(rec, scene0)
    C0 = scene0.image_centers()
    ba, ba_info = bundle_adjust(rec, refine_intrinsics=refine_intrinsics, quiet=quiet)
    scene1 = colmap_io.scene_from_reconstruction(ba)
    err1 = colmap_io.pixel_errors(ba, scene1)

    # frame check: the same images, camera centres moved by BA only (no gauge jump)
    same = np.array_equal(scene0.image_ids, scene1.image_ids)
    shift = np.linalg.norm(scene1.image_centers() - C0, axis=1) if same else np.array([np.inf])
    extent = float(np.linalg.norm(np.ptp(C0, axis=0))) or 1.0

    # observations BA dropped (behind a camera)
    k0 = _keys(scene0.image_ids[scene0.obs_image], scene0.obs_point2D_idx)
    k1 = _keys(scene1.image_ids[scene1.obs_image], scene1.obs_point2D_idx)
    dropped = ~np.isin(k0, k1)

    tau = _thresholds(scene1, (1.0 + outlier_factor) * sigma_px, tau_px_per_camera)
    outlier, remove_obs, remove_points = _outlier_rule(ba, scene1, norm, tau, min_track_length)
    out = colmap_io.apply_solution(ba, scene1, scene1.frame_translations, scene1.points, remove_obs, remove_points)
    err2 = err1[~remove_obs]

    removed = np.concatenate([removed_rows(scene0, dropped), removed_rows(scene1, remove_obs)]).reshape(-1, 3)
    reason = np.concatenate([np.full(int(dropped.sum()), RemovalReason.REFINE_OUTLIER),
                             np.where(outlier[remove_obs], RemovalReason.REFINE_OUTLIER, RemovalReason.SHORT_TRACK)])

    info = {
        "refine_intrinsics": bool(refine_intrinsics),
        "rule": f"pixel residual ({norm} norm) > (1 + {outlier_factor}) x sigma"
                + (" of its camera" if tau_px_per_camera else "") + " after BA",
        "threshold_px": float((1.0 + outlier_factor) * sigma_px),
        "threshold_px_per_camera": {str(k): float(v) for k, v in (tau_px_per_camera or {}).items()},
        "error_px_before_ba": _stats(err0),
        "error_px_after_ba": _stats(err1),
        "error_px_final": _stats(err2),
        "observations_before": int(scene0.num_observations),
        "observations_dropped_by_ba": int(dropped.sum()),
        "removed_by_rule": int(outlier.sum()),
        "removed_short_track": int((remove_obs & ~outlier).sum()),
        "points_removed": int(remove_points.sum()),
        "observations_after": int((~remove_obs).sum()),
        "points_after": int((~remove_points).sum()),
        "camera_centre_shift_max": float(shift.max()),
        "camera_centre_shift_relative": float(shift.max() / extent),
        "ba_seconds": ba_info["seconds"],
        "seconds": time.perf_counter() - t0,
    }
    return Refined(out, info, removed, reason.astype(np.int64), err2)


def _outlier_rule(ba, scene, norm: str, tau: np.ndarray, min_track_length: int):
    """The outlier rule once more, at the BA estimate: (outlier (N,), observations to remove (N,), points to
    remove (P,): those left with fewer than ``min_track_length`` observations)."""
    r = pixel_residual_vectors(ba, scene)
    size = np.abs(r).max(axis=1) if norm == "inf" else np.abs(r).sum(axis=1)
    outlier = ~(size <= tau)
    track = np.bincount(scene.obs_point[~outlier], minlength=scene.num_points)
    remove_points = track < int(min_track_length)
    return outlier, outlier | remove_points[scene.obs_point], remove_points


def _thresholds(scene, default_px: float, per_camera: dict | None) -> np.ndarray:
    """(N,) the threshold of every observation: its camera's in ``per_camera``, else ``default_px``."""
    cams = scene.image_camera_ids[scene.obs_image]
    if not per_camera:
        return np.full(len(cams), float(default_px))
    ids = np.array(sorted(per_camera), dtype=np.int64)
    values = np.array([float(per_camera[k]) for k in ids])
    pos = np.clip(np.searchsorted(ids, cams), 0, len(ids) - 1)
    return np.where(ids[pos] == cams, values[pos], float(default_px))
