"""Run one estimator (through ``colmap_linf.clean``) or a COLMAP baseline on a model, uniformly."""

from __future__ import annotations

import time

import numpy as np

from ..errors import ColmapLinfError
from ..pipeline.clean import clean
from ..pipeline.options import CleanOptions, RemovalReason

# options the benchmarks ask of estimators that may not be registered yet; dropped if the estimator rejects them
EXPECTED_OPTIONS: dict[str, dict] = {}


def run_estimator(rec, name: str, sigma: float, estimator_options: dict | None = None, **clean_kwargs) -> dict:
    """Clean ``rec`` with estimator ``name``; returns kept-observation keys, timings and info (or an error)."""
    opts = dict(EXPECTED_OPTIONS.get(name, {}))
    opts.update(estimator_options or {})
    t0 = time.perf_counter()
    try:
        try:
            res = clean(rec, CleanOptions(estimator=name, sigma=sigma, estimator_options=opts, **clean_kwargs))
        except ColmapLinfError as exc:
            if opts and "has no option" in str(exc):
                res = clean(rec, CleanOptions(estimator=name, sigma=sigma, **clean_kwargs))
                opts = {}
            else:
                raise
    except ColmapLinfError as exc:
        return {"error": str(exc), "seconds": time.perf_counter() - t0}
    seconds = time.perf_counter() - t0
    info = res.estimator_info or {}
    return {
        "result": res,
        "reconstruction": res.reconstruction,
        "removed_keys": res.removed[:, :2],  # image_id, point2D_idx
        "outlier_keys": res.removed[np.isin(res.removed_reason, [RemovalReason.OUTLIER,
                                                                 RemovalReason.REFIT_OUTLIER]), :2],
        "seconds": seconds,
        "cycles": info.get("cycles"),
        "estimator_options": opts,
        "counts": res.counts,
    }


def keys(pairs: np.ndarray) -> np.ndarray:
    """(K, 2) image_id, point2D_idx -> (K,) int64 keys."""
    pairs = np.asarray(pairs, np.int64).reshape(-1, 2)
    return pairs[:, 0] * 10_000_000 + pairs[:, 1]
