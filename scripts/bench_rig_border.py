"""The rig scale column on ``fast`` (the border of its Schur system) against Clarabel, one synthetic rig scene.

    python scripts/bench_rig_border.py [--frames 20] [--points 1000] [--cams 2] [--linf-frames 8]

Prints, per solver, the slack LP's iterations, seconds (warm: numba's kernels loaded by a first small solve),
objective and lambda; then the L-inf bisection (``linf``'s levels) on a smaller rig scene with ``fast`` and
with Clarabel: programs, iterations, seconds and the bracket. Timings are whatever the machine gives.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from colmap_linf.colmap_io import scene_from_reconstruction
from colmap_linf.datasets.synthetic import make_scene
from colmap_linf.estimators.linf import linf_units, minimize_max_residual
from colmap_linf.problem import build_residual_model, build_slack_lp
from colmap_linf.solvers import SolverOptions, fast_ipm, get_backend


def rig_model(frames: int, points: int, cams: int, seed: int = 4):
    syn = make_scene(num_frames=frames, num_points=points, cameras_per_rig=cams, outlier_ratio=0.1,
                     camera_model="OPENCV", seed=seed)
    sc = scene_from_reconstruction(syn.reconstruction)
    fixed = np.zeros(sc.num_frames, bool)
    fixed[0] = True
    return sc, build_residual_model(sc, fixed, np.zeros((sc.num_frames, 3)), rig_scale=True)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=20)
    ap.add_argument("--points", type=int, default=1000)
    ap.add_argument("--cams", type=int, default=2)
    ap.add_argument("--linf-frames", type=int, default=8)
    ap.add_argument("--linf-points", type=int, default=200)
    a = ap.parse_args()
    print(f"load {os.getloadavg()[0]:.1f}")
    sc, model = rig_model(a.frames, a.points, a.cams)
    lp = build_slack_lp(model, 3.0 * sc.obs_norm_per_px)
    lam = model.layout.scale_column
    _, small = rig_model(3, 30, 2)
    get_backend("fast").solve(build_slack_lp(small, 1e-3), SolverOptions())  # warm-up: numba loads its kernels
    print(f"slack LP: {model.num_observations} observations, {a.frames} frames x {a.cams} cameras, "
          f"{len(model.layout.point_column)} points")
    for name, kernels in (("fast", "auto"), ("fast", "numpy"), ("clarabel", "auto")):
        fast_ipm.KERNELS = kernels
        t = time.perf_counter()
        r = get_backend(name).solve(lp, SolverOptions())
        t = time.perf_counter() - t
        label = name if name != "fast" else f"fast ({'numba' if kernels == 'auto' else 'numpy'})"
        print(f"  {label:14s} backend {r.backend:8s} {r.iterations:3d} iterations {t:7.2f} s "
              f"objective {r.objective:.10g} lambda {r.x[lam]:.9f}")
    fast_ipm.KERNELS = "auto"
    sc, model = rig_model(a.linf_frames, a.linf_points, a.cams, seed=5)
    scaled, _ = linf_units(model, 1.0 / sc.obs_norm_per_px)
    print(f"linf bisection: {model.num_observations} observations")
    for name in ("fast", "clarabel"):
        t = time.perf_counter()
        sol = minimize_max_residual(scaled, "inf", "bisection", 1e-3, backend=get_backend(name))
        t = time.perf_counter() - t
        backends = sorted({r.backend for r in sol.solves})
        print(f"  {name:8s} {len(sol.solves):2d} programs on {backends} {sum(r.iterations for r in sol.solves):4d} "
              f"iterations {t:7.2f} s bracket [{sol.gamma_lower:.6f}, {sol.gamma_upper:.6f}] px")


if __name__ == "__main__":
    main()
