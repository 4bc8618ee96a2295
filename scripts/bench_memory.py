#!/usr/bin/env python
"""Peak memory of one clean on a synthetic model of a given size (for docs/reliability.md).

Prints observations, peak RSS (MB), bytes per observation above the baseline,
the --max-memory estimate and seconds. With --time-limit the solve stops after
its first interior-point iterations (the KKT factor is allocated in the first),
which measures the peak of a model too slow to solve here. Example:
    python scripts/bench_memory.py --frames 50 --points 5000
    python scripts/bench_memory.py --frames 100 --points 10000 --time-limit 60
"""

from __future__ import annotations

import argparse
import os
import resource
import time

from colmap_linf import CleanOptions, SolverError, clean
from colmap_linf.colmap_io import scene_from_reconstruction
from colmap_linf.datasets.synthetic import make_scene
from colmap_linf.pipeline.limits import estimate_clean_bytes


def rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def main(frames: int, points: int, solver: str, time_limit: float | None = None) -> None:
    syn = make_scene(num_frames=frames, num_points=points, noise_px=0.5, outlier_ratio=0.05, seed=3)
    scene = scene_from_reconstruction(syn.reconstruction)
    base = rss()
    est = estimate_clean_bytes(scene.num_observations, scene.num_frames, scene.num_points, solver)
    t0 = time.perf_counter()
    try:
        res = clean(syn.reconstruction, CleanOptions(solver=solver, max_memory=0, time_limit=time_limit))
        outliers = res.num_removed_outliers
    except SolverError as exc:  # --time-limit: the build and the first factorizations have happened
        outliers = f"none (stopped: {exc.status})"
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    print(f"observations {scene.num_observations} frames {scene.num_frames} points {scene.num_points} "
          f"baseline_MB {base >> 20} peak_MB {peak >> 20} bytes_per_obs {(peak - base) // scene.num_observations} "
          f"estimate_MB {est >> 20} seconds {time.perf_counter() - t0:.1f} outliers {outliers}",
          flush=True)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--points", type=int, default=5000)
    ap.add_argument("--solver", default="clarabel")
    ap.add_argument("--time-limit", type=float, default=None,
                    help="stop the solver after this many seconds (peak memory of build + first iterations)")
    a = ap.parse_args()
    main(a.frames, a.points, a.solver, a.time_limit)
