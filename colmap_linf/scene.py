"""The scene as plain numpy arrays: what the estimators see of a COLMAP model.

A :class:`Scene` holds, for every observation (one 2D point of one image that
belongs to a 3D point's track), the indices of its frame, image and point,
its pixel coordinates and its normalized (undistorted) image coordinates, and
the known parts of the camera model: the frame rotations (kept fixed) and the
sensor-from-rig transforms of the images. Nothing here depends on pycolmap;
:mod:`colmap_linf.colmap_io` fills it.

Geometry. For an observation of point ``X`` in image ``i`` of frame ``f``::

    x_cam = R_s (R_f X + t_f) + t_s = R_c X + R_s t_f + t_s,   R_c = R_s R_f

with ``(R_f, t_f)`` the frame's ``rig_from_world`` and ``(R_s, t_s)`` the
image's ``sensor_from_rig``. The unknowns are ``t_f`` and ``X``; the residual
of the normalized measurement ``(u, v)`` is ``(u - x/z, v - y/z)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Scene:
    """Observations, fixed rotations and intrinsics of one model, as numpy."""

    # --- frames (the rigid bodies whose translations are estimated) ---
    frame_ids: np.ndarray  # (F,) COLMAP frame ids
    frame_rotations: np.ndarray  # (F, 3, 3) rig_from_world rotations (fixed)
    frame_translations: np.ndarray  # (F, 3) rig_from_world translations of the input
    # --- images (one sensor of one frame) ---
    image_ids: np.ndarray  # (I,) COLMAP image ids
    image_frame: np.ndarray  # (I,) index into frames
    image_camera_ids: np.ndarray  # (I,) COLMAP camera id of each image
    sensor_rotations: np.ndarray  # (I, 3, 3) sensor_from_rig rotation
    sensor_translations: np.ndarray  # (I, 3) sensor_from_rig translation
    # --- 3D points ---
    point_ids: np.ndarray  # (P,) COLMAP point3D ids
    points: np.ndarray  # (P, 3) input positions
    # --- observations ---
    obs_image: np.ndarray  # (N,) index into images
    obs_point: np.ndarray  # (N,) index into points
    obs_point2D_idx: np.ndarray  # (N,) index of the 2D point in its image
    obs_xy: np.ndarray  # (N, 2) pixel coordinates
    obs_uv: np.ndarray  # (N, 2) normalized undistorted coordinates (cam_from_img)
    obs_norm_per_px: np.ndarray  # (N,) normalized units per pixel at this observation
    extras: dict = field(default_factory=dict)

    # ------------------------------------------------------------------
    @property
    def num_frames(self) -> int:
        return len(self.frame_ids)

    @property
    def num_images(self) -> int:
        return len(self.image_ids)

    @property
    def num_points(self) -> int:
        return len(self.point_ids)

    @property
    def num_observations(self) -> int:
        return len(self.obs_image)

    @property
    def obs_frame(self) -> np.ndarray:
        return self.image_frame[self.obs_image]

    def image_rotations(self) -> np.ndarray:
        """(I, 3, 3) cam_from_world rotations R_s R_f."""
        return np.einsum("iab,ibc->iac", self.sensor_rotations, self.frame_rotations[self.image_frame])

    def image_translations(self, frame_translations: np.ndarray | None = None) -> np.ndarray:
        """(I, 3) cam_from_world translations R_s t_f + t_s."""
        t_f = self.frame_translations if frame_translations is None else frame_translations
        return np.einsum("iab,ib->ia", self.sensor_rotations, t_f[self.image_frame]) + self.sensor_translations

    def frame_centers(self, frame_translations: np.ndarray | None = None) -> np.ndarray:
        """(F, 3) rig centres -R_f^T t_f in world coordinates."""
        t_f = self.frame_translations if frame_translations is None else frame_translations
        return -np.einsum("fba,fb->fa", self.frame_rotations, t_f)

    def image_centers(self, frame_translations: np.ndarray | None = None) -> np.ndarray:
        """(I, 3) camera centres in world coordinates."""
        R = self.image_rotations()
        t = self.image_translations(frame_translations)
        return -np.einsum("iba,ib->ia", R, t)

    def camera_points(self, frame_translations=None, points=None) -> np.ndarray:
        """(N, 3) every observed point in its camera's coordinates."""
        X = self.points if points is None else points
        R = self.image_rotations()[self.obs_image]
        t = self.image_translations(frame_translations)[self.obs_image]
        return np.einsum("nab,nb->na", R, X[self.obs_point]) + t

    def normalized_residuals(self, frame_translations=None, points=None) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) residuals u - x/z in normalized coordinates, and (N,) depths z."""
        xc = self.camera_points(frame_translations, points)
        z = xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            proj = xc[:, :2] / z[:, None]
        return self.obs_uv - proj, z

    def pixel_residuals_approx(self, frame_translations=None, points=None) -> np.ndarray:
        """(N,) L-inf residual per observation in pixels, via the local pixel scale."""
        r, _ = self.normalized_residuals(frame_translations, points)
        return np.abs(r).max(axis=1) / self.obs_norm_per_px

    def triangulation_angles(self) -> np.ndarray:
        """(P,) largest angle (radians) between rays of a point's track, input poses.

        Two vectorized passes: the ray farthest (in angle) from the track's
        first ray, then the largest angle to that ray. Exact for tracks of
        two or three rays, and never below half the true maximum otherwise.
        """
        C = self.image_centers()[self.obs_image]
        d = self.points[self.obs_point] - C
        d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-300)
        P = self.num_points
        first = np.full(P, self.num_observations)  # each point's first observation
        np.minimum.at(first, self.obs_point, np.arange(self.num_observations))
        ref = d[first[self.obs_point]]
        cos = np.clip(np.einsum("na,na->n", d, ref), -1.0, 1.0)
        # pick the ray with the smallest cosine to the first ray
        far = np.full(P, -1)
        best = np.full(P, np.inf)
        np.minimum.at(best, self.obs_point, cos)
        is_far = cos <= best[self.obs_point]
        far[self.obs_point[is_far]] = np.nonzero(is_far)[0]
        ref2 = d[far[self.obs_point]]
        cos2 = np.clip(np.einsum("na,na->n", d, ref2), -1.0, 1.0)
        worst = np.full(P, 1.0)
        np.minimum.at(worst, self.obs_point, cos2)
        return np.arccos(worst)

    def track_lengths(self) -> np.ndarray:
        return np.bincount(self.obs_point, minlength=self.num_points)


@dataclass
class SubScene:
    """A part of a scene, with maps back to the parent's indices."""

    scene: Scene
    frames: np.ndarray  # (F',) parent frame index of each frame
    images: np.ndarray  # (I',) parent image index
    points: np.ndarray  # (P',) parent point index
    observations: np.ndarray  # (N',) parent observation index


def subset(scene: Scene, obs_mask: np.ndarray) -> SubScene:
    """The scene restricted to the observations in ``obs_mask`` (bool mask or index array) and what they touch."""
    obs_mask = np.asarray(obs_mask)
    obs = np.nonzero(obs_mask)[0] if obs_mask.dtype == bool else np.sort(obs_mask)
    images, img_inv = np.unique(scene.obs_image[obs], return_inverse=True)
    points, pt_inv = np.unique(scene.obs_point[obs], return_inverse=True)
    frames, fr_inv = np.unique(scene.image_frame[images], return_inverse=True)
    sub = Scene(
        frame_ids=scene.frame_ids[frames],
        frame_rotations=scene.frame_rotations[frames],
        frame_translations=scene.frame_translations[frames],
        image_ids=scene.image_ids[images],
        image_frame=fr_inv.ravel(),
        image_camera_ids=scene.image_camera_ids[images],
        sensor_rotations=scene.sensor_rotations[images],
        sensor_translations=scene.sensor_translations[images],
        point_ids=scene.point_ids[points],
        points=scene.points[points],
        obs_image=img_inv.ravel(),
        obs_point=pt_inv.ravel(),
        obs_point2D_idx=scene.obs_point2D_idx[obs],
        obs_xy=scene.obs_xy[obs],
        obs_uv=scene.obs_uv[obs],
        obs_norm_per_px=scene.obs_norm_per_px[obs],
    )
    return SubScene(sub, frames, images, points, obs)


def point_groups(scene: Scene, obs_mask: np.ndarray, points_per_group: int) -> list[SubScene]:
    """Sub-scenes of at most ``points_per_group`` points each, with all their observations in ``obs_mask``.

    With every pose fixed the points are independent problems: these groups
    can be solved separately (one task each). One sort, then slices: O(N log N).
    """
    obs = np.nonzero(obs_mask)[0]
    order = obs[np.argsort(scene.obs_point[obs], kind="stable")]
    _, starts = np.unique(scene.obs_point[order], return_index=True)
    bounds = np.append(starts[:: max(1, int(points_per_group))], len(order))
    return [subset(scene, order[a:b]) for a, b in zip(bounds[:-1], bounds[1:])]


def connected_components(scene: Scene, obs_mask: np.ndarray | None = None) -> tuple[int, np.ndarray]:
    """Components of the frame-point graph; returns (count, (F,) label per frame).

    Frames with no observation in ``obs_mask`` get label -1; the others are
    numbered in the order of their smallest frame index (as scipy's
    ``csgraph.connected_components`` numbers them). Minimum-label propagation
    with pointer jumping in numpy (one sort, then O(N) per round; a few
    rounds): this avoids importing ``scipy.sparse.csgraph``, which pulls in
    ``scipy.linalg`` (0.1-0.25 s of every ``clean``). tests/test_components.py
    compares it with scipy's.
    """
    mask = np.ones(scene.num_observations, bool) if obs_mask is None else obs_mask
    F = scene.num_frames
    f = scene.obs_frame[mask]
    p = scene.obs_point[mask]
    used = np.zeros(F, bool)
    used[f] = True
    frame_labels = np.full(F, -1, dtype=np.int64)
    if len(f) == 0:
        return 0, frame_labels
    by_point = np.argsort(p, kind="stable")
    pf, pp = f[by_point], p[by_point]
    starts = np.flatnonzero(np.r_[True, pp[1:] != pp[:-1]])
    point_of = np.repeat(np.arange(len(starts)), np.diff(np.r_[starts, len(pp)]))
    label = np.arange(F)
    while True:
        point_min = np.minimum.reduceat(label[pf], starts)  # smallest label among each point's frames
        new = label.copy()
        np.minimum.at(new, pf, point_min[point_of])  # each frame: the smallest label of its points
        new = new[new]  # pointer jumping: a label is a frame index of the same component
        if np.array_equal(new, label):
            break
        label = new
    uniq, frame_labels[used] = np.unique(label[used], return_inverse=True)
    return len(uniq), frame_labels
