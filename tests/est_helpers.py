"""Helpers shared by the estimator tests (synthetic scenes with ground truth)."""

from __future__ import annotations

import numpy as np

from colmap_linf.colmap_io import scene_from_reconstruction
from colmap_linf.problem import build_residual_model

from conftest import pairs  # noqa: F401  (re-exported for the estimator tests)


def centers(rec):
    ids = sorted(rec.reg_image_ids())
    return np.array([rec.images[i].projection_center() for i in ids])


def normalized_center_error(est, true):
    """Paper's accuracy (Dalalyan & Keriven, J. Math. Imaging Vision 2012, section 7.2).

    Centred, unit mean distance, largest centre distance.
    """
    e = est - est.mean(0)
    t = true - true.mean(0)
    e /= np.linalg.norm(e, axis=1).mean()
    t /= np.linalg.norm(t, axis=1).mean()
    return float(np.linalg.norm(e - t, axis=1).max())


def sfm_model(reconstruction):
    """(model with frame 0 fixed at the origin, px_per_norm (N,), scene)."""
    sc = scene_from_reconstruction(reconstruction)
    fixed = np.zeros(sc.num_frames, bool)
    fixed[0] = True
    model = build_residual_model(sc, fixed, np.zeros((sc.num_frames, 3)))
    return model, 1.0 / sc.obs_norm_per_px, sc
