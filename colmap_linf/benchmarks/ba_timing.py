"""pycolmap bundle adjustment as a timing reference (scripts/bench_speed.py).

Runs COLMAP's default bundle adjustment on a copy of the reconstruction (the
input is never modified) and returns the wall time and Ceres' summary
figures. Only the speed benchmark uses it: it is the yardstick the fast LP
solver is measured against.
"""

from __future__ import annotations

import os
import time

from ..colmap_io import get_pycolmap
from ..colmap_io.bundle_adjustment import ba_options
from ..log import capture_native_output


def bundle_adjust(rec, refine_intrinsics: bool = False, positions_only: bool = False, max_iterations: int = 100,
                  quiet: bool = True) -> dict:
    """Bundle-adjust a copy of ``rec``; returns seconds, iterations, initial/final cost, the adjusted copy."""
    pycolmap = get_pycolmap()
    work = pycolmap.Reconstruction(rec)
    opts = ba_options(refine_intrinsics=refine_intrinsics, constant_rotation=positions_only,
                      max_iterations=max_iterations)
    with capture_native_output(quiet):
        t0 = time.perf_counter()
        summary = pycolmap.bundle_adjustment(work, opts)
        seconds = time.perf_counter() - t0
    out = {"seconds": seconds, "reconstruction": work}
    out.update(_summary_numbers(summary))
    return out


def _summary_numbers(summary) -> dict:
    """The step counts and costs of a pycolmap BA summary (on it or on its ``ceres_summary``)."""
    out = {}
    for name in ("num_successful_steps", "num_unsuccessful_steps", "initial_cost", "final_cost"):
        value = getattr(summary, name, None)
        if value is None and hasattr(summary, "ceres_summary"):
            value = getattr(summary.ceres_summary, name, None)
        if isinstance(value, (int, float)):
            out[name] = value
    return out


def default_ba_roundtrip(src, dst, table_options: bool = False) -> dict:
    """What a pycolmap user runs: read ``src``, ``pycolmap.bundle_adjustment`` with its default options, write ``dst``.

    ``BundleAdjustmentOptions()`` as constructed (pycolmap 4.2: focal length
    and extra parameters refined, principal point fixed, trivial loss, Ceres
    LM, at most 100 iterations, all threads, a summary printed). With
    ``table_options`` the options of the speed table up to 2026-12-12 instead
    (:func:`ba_options`: intrinsics and sensor offsets fixed, no summary).
    Binary output; the per-phase seconds are returned.
    """
    pycolmap = get_pycolmap()
    t0 = time.perf_counter()
    rec = pycolmap.Reconstruction(str(src))
    t1 = time.perf_counter()
    opts = ba_options() if table_options else pycolmap.BundleAdjustmentOptions()
    summary = pycolmap.bundle_adjustment(rec, opts)
    t2 = time.perf_counter()
    os.makedirs(dst, exist_ok=True)
    rec.write_binary(str(dst))
    t3 = time.perf_counter()
    out = {"read_s": t1 - t0, "ba_s": t2 - t1, "write_s": t3 - t2}
    out.update(_summary_numbers(summary))
    return out
