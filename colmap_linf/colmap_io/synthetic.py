"""Synthetic scenes with known outliers (pycolmap's synthesizer plus gross 2D offsets).

Used by the sample-scene script, the tests and the benchmarks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SyntheticScene:
    reconstruction: object  # the corrupted pycolmap.Reconstruction
    truth: object  # the same scene before noise and corruption
    outliers: np.ndarray  # (K, 2) int64: image_id, point2D_idx of corrupted observations


def make_scene(num_frames: int = 10, num_points: int = 300, cameras_per_rig: int = 1, num_rigs: int = 1,
               noise_px: float = 0.5, outlier_ratio: float = 0.1, outlier_offset_px: float = 20.0,
               camera_model: str = "SIMPLE_RADIAL", seed: int = 0, track_length: int = -1) -> SyntheticScene:
    """A synthetic model: Gaussian 2D noise plus gross offsets on a fraction of observations.

    Offsets follow the paper's protocol (000_..., section 7.2): each coordinate
    of a corrupted observation moves by ``sign * (a + Exp(1)) * scale`` pixels
    with ``a * scale = outlier_offset_px``, so every outlier is at least
    ``outlier_offset_px`` off in both coordinates. ``track_length`` > 0 limits
    each point to that many images (default: every point in every image).
    """
    import pycolmap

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
    pairs = [(img_id, p2d) for img_id in sorted(rec.reg_image_ids())
             for p2d in rec.images[img_id].get_observation_point2D_idxs()]
    pairs = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    k = int(round(outlier_ratio * len(pairs)))
    chosen = pairs[np.sort(rng.choice(len(pairs), size=k, replace=False))] if k else pairs[:0]
    scale = outlier_offset_px / 5.0
    for image_id, p2d in chosen.tolist():
        off = rng.choice([-1.0, 1.0], size=2) * (5.0 + rng.exponential(1.0, size=2)) * scale
        pt = rec.images[image_id].points2D[p2d]
        pt.xy = pt.xy + off
    rec.update_point_3d_errors()
    return SyntheticScene(rec, truth, chosen)


def write_outlier_list(path, outliers: np.ndarray) -> None:
    np.savetxt(path, outliers, fmt="%d", header="image_id point2D_idx", comments="# ")
