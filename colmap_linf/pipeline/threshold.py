"""The outlier threshold of every observation and the LP band, from the option or the input's residuals.

With ``sigma="auto"`` the threshold is calibrated on the input
(:func:`colmap_linf.pipeline.decision.calibrated_threshold`: robust noise per
camera, a Gaussian quantile at the false-alarm level, never below the mapper's
own filter); a number is the LP band itself.
"""

from __future__ import annotations

import numpy as np

from ..errors import InputError
from ..scene import Scene
from . import decision


def noise_level(scene: Scene, errors_px: np.ndarray | None = None) -> float:
    """Robust per-coordinate noise level v (pixels): 1.4826 x median |residual coordinate|."""
    r_px, valid = input_residuals_px(scene)
    if not valid.any():
        raise InputError("no observation lies in front of its camera: cannot estimate sigma")
    return decision.robust_noise(r_px[valid])


def auto_sigma(noise_px: float, num_measurements: int) -> float:
    """sigma = v sqrt(4 log N) (Dalalyan & Keriven, section 5.2, Gaussian noise)."""
    return float(noise_px * np.sqrt(4.0 * np.log(max(num_measurements, 2))))


def input_residuals_px(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) residuals of the input in pixels (local pixel scale) and (N,) bool: in front of the camera."""
    r, z = scene.normalized_residuals()
    r_px = r / scene.obs_norm_per_px[:, None]
    return r_px, (z > 0) & np.all(np.isfinite(r_px), axis=1)


def choose_threshold(scene: Scene, sigma: float | str, outlier_factor: float = 0.25,
                     false_alarm: float = 1e-4,
                     mapper_max_error: float = 4.0) -> tuple[decision.Threshold, float, float]:
    """The outlier threshold of every observation, the LP band sigma and the input's noise level (pixels).

    ``sigma="auto"``: the calibrated threshold of :func:`colmap_linf.decision.calibrated_threshold`
    (robust noise per camera, Gaussian quantile at ``false_alarm``, never below the mapper's
    ``mapper_max_error``); the LP band is then tau / (1 + outlier_factor), so that the
    estimator's own rule (residual > (1 + factor) sigma) flags exactly what exceeds tau.
    A number: sigma as given, tau = (1 + outlier_factor) sigma.
    """
    r_px, valid = input_residuals_px(scene)
    if not valid.any():
        raise InputError("no observation lies in front of its camera: cannot estimate sigma")
    noise_px = decision.robust_noise(r_px[valid])
    if sigma != "auto":
        return (decision.fixed_threshold((1.0 + outlier_factor) * float(sigma), scene.num_observations),
                float(sigma), noise_px)
    opts = decision.DecisionOptions(false_alarm=false_alarm, mapper_max_error_px=mapper_max_error)
    thr = decision.calibrated_threshold(r_px, scene.image_camera_ids[scene.obs_image], opts, valid)
    if not np.all(thr.tau_px > 0):
        raise InputError("the input's residuals are all zero: give --sigma explicitly")
    return thr, float(np.median(thr.tau_px)) / (1.0 + outlier_factor), noise_px


def choose_sigma(scene: Scene, sigma: float | str) -> tuple[float, float]:
    """(LP band sigma in pixels, the input's noise level in pixels); ``sigma`` is a number or ``"auto"``."""
    _, sigma_px, noise_px = choose_threshold(scene, sigma)
    return sigma_px, noise_px
