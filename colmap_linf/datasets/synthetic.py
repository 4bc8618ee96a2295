"""Synthetic scenes with known outliers (pycolmap's synthesizer plus gross 2D offsets).

Used by the sample-scene script, the tests and the benchmarks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..colmap_io import get_pycolmap


@dataclass
class SyntheticScene:
    reconstruction: object  # the corrupted pycolmap.Reconstruction
    truth: object  # the same scene before noise and corruption
    outliers: np.ndarray  # (K, 2) int64: image_id, point2D_idx of corrupted observations


def make_scene(num_frames: int = 10, num_points: int = 300, cameras_per_rig: int = 1, num_rigs: int = 1,
               noise_px: float = 0.5, outlier_ratio: float = 0.1, outlier_offset_px: float = 20.0,
               camera_model: str = "SIMPLE_RADIAL", seed: int = 0, track_length: int = -1) -> SyntheticScene:
    """A synthetic model: Gaussian 2D noise plus gross offsets on a fraction of observations.

    Offsets follow the protocol of Dalalyan & Keriven ("Robust estimation for
    an inverse problem arising in multiview geometry", J. Math. Imaging
    Vision, section 7.2): each coordinate
    of a corrupted observation moves by ``sign * (a + Exp(1)) * scale`` pixels
    with ``a * scale = outlier_offset_px``, so every outlier is at least
    ``outlier_offset_px`` off in both coordinates. ``track_length`` > 0 limits
    each point to that many images (default: every point in every image).
    """
    pycolmap = get_pycolmap()
    pycolmap.set_random_seed(seed)
    opts = pycolmap.SyntheticDatasetOptions()
    opts.num_rigs = num_rigs
    opts.num_cameras_per_rig = cameras_per_rig
    opts.num_frames_per_rig = num_frames
    opts.num_points3D = num_points
    opts.num_points2D_without_point3D = 5
    opts.track_length = int(track_length)
    opts.camera_model_id = getattr(pycolmap.CameraModelId, camera_model)
    if camera_model == "OPENCV":
        opts.camera_params = [1200.0, 1180.0, 512.0, 384.0, 0.02, -0.01, 0.001, 0.0005]
    elif camera_model == "PINHOLE":
        opts.camera_params = [1200.0, 1200.0, 512.0, 384.0]
    truth = pycolmap.synthesize_dataset(opts)
    rec = pycolmap.Reconstruction(truth)
    noise = pycolmap.SyntheticNoiseOptions()
    noise.point2D_stddev = noise_px
    pycolmap.synthesize_noise(noise, rec)

    rng = np.random.default_rng(seed)
    chosen = choose_observations(rec, outlier_ratio, rng)
    scale = outlier_offset_px / 5.0
    for image_id, p2d in chosen.tolist():
        off = rng.choice([-1.0, 1.0], size=2) * (5.0 + rng.exponential(1.0, size=2)) * scale
        pt = rec.images[image_id].points2D[p2d]
        pt.xy = pt.xy + off
    rec.update_point_3d_errors()
    return SyntheticScene(rec, truth, chosen)


def choose_observations(rec, ratio: float, rng) -> np.ndarray:
    """(K, 2) image_id, point2D_idx of a random ``ratio`` of the observations in registered images, sorted."""
    pairs = [(img_id, p2d) for img_id in sorted(rec.reg_image_ids())
             for p2d in rec.images[img_id].get_observation_point2D_idxs()]
    pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    k = int(round(ratio * len(pairs)))
    return pairs[np.sort(rng.choice(len(pairs), size=k, replace=False))] if k else pairs[:0]


def write_outlier_list(path, outliers: np.ndarray) -> None:
    np.savetxt(path, outliers, fmt="%d", header="image_id point2D_idx", comments="# ")


# ----------------------------------------------------------------------------- corridor-like scene
@dataclass
class ArrayScene:
    """A scene as arrays (PINHOLE camera, poses, tracks), before it becomes a pycolmap model."""

    camera: np.ndarray  # (4,) fx, fy, cx, cy
    size: tuple  # (width, height)
    R: np.ndarray  # (I, 3, 3) cam_from_world
    t: np.ndarray  # (I, 3)
    points: np.ndarray  # (P, 3) true points
    obs_image: np.ndarray  # (N,)
    obs_point: np.ndarray  # (N,)
    xy_true: np.ndarray  # (N, 2) exact projections
    xy: np.ndarray  # (N, 2) noisy measurements

    def centers(self) -> np.ndarray:
        return -np.einsum("iba,ib->ia", self.R, self.t)


def corridor_scene(num_frames: int = 11, num_points: int = 740, noise_px: float = 0.15, step: float = 0.15,
                   seed: int = 0, max_tries: int = 20) -> ArrayScene:
    """A forward-moving camera in a box-shaped corridor (like the VGG corridor: 11 frames, ~740 points).

    Points lie on the four walls of x, y in [-1, 1], z in [1.2, 9]; the camera
    moves along +z by ``step`` per frame with small random rotations (< 1 deg).
    Each point is tracked over a random window of consecutive frames (length 3-12,
    uniform), cut to the frames where it projects into the 512 x 512 image;
    points seen fewer than twice are dropped. Gaussian noise ``noise_px`` per
    coordinate. About 5.2 observations per point (the corridor: 3,813 / 729).
    """
    from scipy.spatial.transform import Rotation

    rng = np.random.default_rng(seed)
    f, W, H = 400.0, 512, 512
    K = np.array([f, f, W / 2, H / 2])
    R = Rotation.from_rotvec(rng.normal(scale=np.radians(0.5), size=(num_frames, 3))).as_matrix()
    C = np.zeros((num_frames, 3))
    C[:, 2] = step * np.arange(num_frames)
    t = -np.einsum("iab,ib->ia", R, C)
    pts, obs_i, obs_p = [], [], []
    n_have = 0
    for _ in range(max_tries):  # batches of candidates until enough points
        M = 4 * num_points
        wall = rng.integers(0, 4, M)
        u = rng.uniform(-1, 1, M)
        z = rng.uniform(1.2, 9.0, M)
        X = np.stack([np.where(wall == 0, -1.0, np.where(wall == 1, 1.0, u)),
                      np.where(wall == 2, -1.0, np.where(wall == 3, 1.0, u)), z], axis=1)
        xc = np.einsum("iab,mb->ima", R, X) + t[:, None]  # (I, M, 3)
        with np.errstate(divide="ignore", invalid="ignore"):
            px = f * xc[..., :2] / xc[..., 2:] + K[2:]
        inside = (xc[..., 2] > 0.3) & np.all((px >= 0) & (px < [W, H]), axis=2)
        start = rng.integers(0, num_frames, M)
        length = rng.integers(3, num_frames + 2, M)
        fr = np.arange(num_frames)[:, None]
        vis = inside & (fr >= start) & (fr < start + length)
        good = np.nonzero(vis.sum(axis=0) >= 2)[0][: num_points - n_have]
        for j in good:  # one per kept candidate point (a few hundred)
            ii = np.nonzero(vis[:, j])[0]
            obs_i.append(ii)
            obs_p.append(np.full(len(ii), n_have))
            pts.append(X[j])
            n_have += 1
        if n_have >= num_points:
            break
    points = np.array(pts)
    obs_image, obs_point = np.concatenate(obs_i), np.concatenate(obs_p)
    xc = np.einsum("nab,nb->na", R[obs_image], points[obs_point]) + t[obs_image]
    xy_true = f * xc[:, :2] / xc[:, 2:] + K[2:]
    xy = xy_true + rng.normal(scale=noise_px, size=xy_true.shape)
    return ArrayScene(K, (W, H), R, t, points, obs_image, obs_point, xy_true, xy)


def array_scene_reconstruction(scene: ArrayScene, xy: np.ndarray | None = None, points: np.ndarray | None = None):
    """A pycolmap model of an :class:`ArrayScene` (one PINHOLE camera; point2D_idx = observation order per image)."""
    from .vgg import build_reconstruction

    xy = scene.xy if xy is None else xy
    X = scene.points if points is None else points
    I = len(scene.R)
    order = np.argsort(scene.obs_image, kind="stable")
    counts = np.bincount(scene.obs_image, minlength=I)
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
    p2d = np.empty(len(order), np.int64)
    p2d[order] = np.arange(len(order)) - starts[scene.obs_image[order]]
    kp = [np.zeros((counts[i], 2)) for i in range(I)]
    for i in range(I):  # one per image
        sel = scene.obs_image == i
        kp[i][p2d[sel]] = xy[sel]
    names = [f"frame_{i:03d}.png" for i in range(I)]
    rec = build_reconstruction(scene.camera[None], [scene.size], np.zeros(I, np.int64), scene.R, scene.t, names, kp,
                               scene.obs_image, p2d, scene.obs_point, X)
    return rec, p2d


def perturb_observations(rec, pairs: np.ndarray, offsets: np.ndarray):
    """A copy of ``rec`` with 2D points ``pairs`` (K, 2: image_id, point2D_idx) moved by ``offsets`` (K, 2) px."""
    pycolmap = get_pycolmap()
    out = pycolmap.Reconstruction(rec)
    for (image_id, p2d), off in zip(np.asarray(pairs).tolist(), np.asarray(offsets, float)):
        pt = out.images[int(image_id)].points2D[int(p2d)]
        pt.xy = pt.xy + off
    out.update_point_3d_errors()
    return out
