"""From the outlier decision to the cleaned model: what goes, why, the write-back, the counts.

Shared by :func:`~colmap_linf.pipeline.clean.clean` and
:func:`~colmap_linf.pipeline.partition.clean_partitioned`: an observation
goes when it is an outlier or its point goes; a point goes when it is a far
point and far points are dropped, or when fewer than ``min_track_length`` of
its observations are left. The result is written into a copy of the input
reconstruction (:func:`colmap_linf.colmap_io.apply_solution`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .. import colmap_io
from ..scene import Scene
from .options import RemovalReason


@dataclass
class Removal:
    """What is removed from a scene, and why."""

    observations: np.ndarray  # (N,) bool
    points: np.ndarray  # (P,) bool
    reason: np.ndarray  # (N,) int64 RemovalReason of every observation (meaningful where removed)

    def rows(self, scene: Scene) -> np.ndarray:
        """(K, 3) int64 image_id, point2D_idx, point3D_id of every removed observation."""
        return removed_rows(scene, self.observations)

    def removed_reasons(self) -> np.ndarray:
        return self.reason[self.observations]


def removed_rows(scene: Scene, remove_obs: np.ndarray) -> np.ndarray:
    """(K, 3) int64 image_id, point2D_idx, point3D_id of the observations ``remove_obs`` (N,)."""
    idx = np.nonzero(remove_obs)[0]
    return np.stack([scene.image_ids[scene.obs_image[idx]], scene.obs_point2D_idx[idx],
                     scene.point_ids[scene.obs_point[idx]]], axis=1).astype(np.int64)


def decide_removal(scene: Scene, outlier: np.ndarray, drop_far: np.ndarray, min_track_length: int,
                   stage1_outlier: np.ndarray | None = None) -> Removal:
    """Outliers ``outlier`` (N,) go; far points ``drop_far`` (P,) and points left with short tracks go.

    ``stage1_outlier`` (N,): the estimator's own outliers; an outlier it kept is a ``REFIT_OUTLIER``
    (removed by the decision stage alone). None: every outlier is the estimator's.
    """
    kept = ~outlier & ~drop_far[scene.obs_point]
    track_after = np.bincount(scene.obs_point[kept], minlength=scene.num_points)
    remove_points = (track_after < int(min_track_length)) | drop_far
    remove_obs = ~kept | remove_points[scene.obs_point]
    by_stage1 = outlier if stage1_outlier is None else stage1_outlier
    reason = np.where(outlier, np.where(by_stage1, RemovalReason.OUTLIER, RemovalReason.REFIT_OUTLIER),
                      np.where(drop_far[scene.obs_point], RemovalReason.FAR_POINT, RemovalReason.SHORT_TRACK))
    return Removal(remove_obs, remove_points, reason.astype(np.int64))


def write_back(reconstruction, scene: Scene, frame_translations: np.ndarray, points: np.ndarray, removal: Removal):
    """(cleaned copy of ``reconstruction``, (N_kept,) pixel errors of its kept observations)."""
    out = colmap_io.apply_solution(reconstruction, scene, frame_translations, points, removal.observations,
                                   removal.points)
    errors = colmap_io.pixel_errors(out, scene, frame_translations, points, obs_mask=~removal.observations)
    return out, errors


def base_counts(scene: Scene, removal: Removal, outlier: np.ndarray, far: np.ndarray,
                stage_counts: dict | None = None) -> dict:
    """The counts every clean reports: images, frames, observations and points before and after, removals."""
    return {
        "images": scene.num_images, "frames": scene.num_frames,
        "observations_before": scene.num_observations, "points_before": scene.num_points,
        "observations_after": int((~removal.observations).sum()), "points_after": int((~removal.points).sum()),
        "removed_outliers": int(outlier.sum()), **(stage_counts or {}),
        "removed_points": int(removal.points.sum()), "far_points": int(far.sum()),
    }
