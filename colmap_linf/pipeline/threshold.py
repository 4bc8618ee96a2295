"""The outlier threshold of every observation and the LP band, from the option or the input's residuals.

With ``sigma="auto"`` the threshold is calibrated on the input
(:func:`colmap_linf.pipeline.decision.calibrated_threshold`: robust noise per
camera, a Gaussian quantile at the false-alarm level, never below the mapper's
own filter); a number is the LP band itself.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..errors import InputError
from ..log import logger
from ..scene import Scene
from . import decision
from .options import outlier_factor


def input_residuals_px(scene: Scene) -> tuple[np.ndarray, np.ndarray]:
    """(N, 2) residuals of the input in pixels (local pixel scale) and (N,) bool: in front of the camera."""
    r, z = scene.normalized_residuals()
    r_px = r / scene.obs_norm_per_px[:, None]
    return r_px, (z > 0) & np.all(np.isfinite(r_px), axis=1)


class ThresholdChoice(NamedTuple):
    """What :func:`choose_threshold` chose."""

    rule: decision.Threshold  # tau_px (N,) of every observation and how it was chosen
    sigma_px: float  # the LP band, pixels
    noise_px: float  # the input's robust noise level, pixels


def choose_threshold(scene: Scene, sigma: float | str, outlier_factor: float = 0.25,
                     false_alarm: float = 1e-4,
                     mapper_max_error: float = 4.0) -> ThresholdChoice:
    """The outlier threshold of every observation, the LP band sigma and the input's noise level (pixels).

    ``sigma="auto"``: the calibrated threshold of :func:`colmap_linf.pipeline.decision.calibrated_threshold`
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
        return ThresholdChoice(decision.fixed_threshold((1.0 + outlier_factor) * float(sigma), scene.num_observations),
                               float(sigma), noise_px)
    opts = decision.DecisionOptions(false_alarm=false_alarm, mapper_max_error_px=mapper_max_error)
    thr = decision.calibrated_threshold(r_px, scene.image_camera_ids[scene.obs_image], opts, valid)
    if not np.all(thr.tau_px > 0):
        raise InputError("the input's residuals are all zero: give --sigma explicitly")
    return ThresholdChoice(thr, float(np.median(thr.tau_px)) / (1.0 + outlier_factor), noise_px)


@dataclass
class ThresholdInForce:
    """The outlier threshold of every observation and the LP band, as :func:`threshold_in_force` chose them."""

    rule: decision.Threshold  # tau_px (N,) and its record
    sigma_px: float  # the LP band, pixels (the median over cameras with sigma auto)
    noise_px: float  # the input's robust noise level, pixels
    false_alarm: float  # the false-alarm level in force (sigma auto)
    mapper_max_error: float  # the mapper's filter in force, pixels (sigma auto)
    factor: float  # the outlier factor in force
    sigma_obs: np.ndarray  # (N,) the LP band of every observation, normalized units

    @property
    def tau_px(self) -> np.ndarray:
        return self.rule.tau_px


def threshold_in_force(scene: Scene, options) -> ThresholdInForce:
    """The threshold and LP band of ``options`` (a CleanOptions) on ``scene``; None fields take their defaults."""
    factor = outlier_factor(options)
    false_alarm = 1e-4 if options.false_alarm is None else float(options.false_alarm)
    mapper_max_error = 4.0 if options.mapper_max_error is None else float(options.mapper_max_error)
    chosen = choose_threshold(scene, options.sigma, factor, false_alarm, mapper_max_error)
    rule, sigma_px, noise_px = chosen.rule, chosen.sigma_px, chosen.noise_px
    logger.info("sigma = %.3f px%s (the LP band); outlier threshold %.3f-%.3f px, %s; input noise level %.3f px",
                sigma_px, " (auto)" if options.sigma == "auto" else "", float(rule.tau_px.min()),
                float(rule.tau_px.max()), rule.rule, noise_px)
    sigma_obs = rule.tau_px / (1.0 + factor) * scene.obs_norm_per_px
    return ThresholdInForce(rule, sigma_px, noise_px, false_alarm, mapper_max_error, factor, sigma_obs)
