#!/usr/bin/env python
"""The `fast` solver's compiled kernels, its numba kernels and its numpy path, on the same LP, in fresh processes.

For each model (a COLMAP model folder, or ``synthetic-45k``: 30 frames x 1,500 points, 5% gross errors, seed
0), an L1-slack LP like ``clean``'s (the largest component, the busiest frame fixed, one band of 2 px for
every observation, no far-point filter) is built and solved by ``fast``
with ``COLMAP_LINF_FAST_KERNELS=c``, ``=numba`` and ``=numpy`` in alternating child processes; each child solves
it twice and reports the second (warm) solve: seconds, iterations and objective. Prints a Markdown table
(medians over ``--rounds``). Timings are measured here, never asserted in tests.

Example::

    python scripts/bench_kernels.py --rounds 3 synthetic-45k ../shared/data/table_ar_text/sparse/0
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def child(model: str) -> None:
    import numpy as np

    from colmap_linf.colmap_io import read_reconstruction, scene_from_reconstruction
    from colmap_linf.problem import build_residual_model, build_slack_lp
    from colmap_linf.scene import connected_components, subset
    from colmap_linf.solvers import SolverOptions, get_backend

    scene = scene_from_reconstruction(read_reconstruction(model))
    n, labels = connected_components(scene)
    sizes = np.bincount(labels[scene.obs_frame], minlength=n)
    sub = subset(scene, labels[scene.obs_frame] == int(np.argmax(sizes))).scene
    fixed = np.zeros(sub.num_frames, bool)
    fixed[int(np.argmax(np.bincount(sub.obs_frame, minlength=sub.num_frames)))] = True
    lp = build_slack_lp(build_residual_model(sub, fixed, np.zeros((sub.num_frames, 3))), 2.0 * sub.obs_norm_per_px)
    out = {}
    for _ in range(2):
        t = time.perf_counter()
        res = get_backend("fast").solve(lp, SolverOptions())
        out = {"seconds": time.perf_counter() - t, "iterations": res.iterations, "objective": res.objective,
               "backend": res.backend, "observations": int(sub.num_observations)}
    print(json.dumps(out))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("models", nargs="*", help="COLMAP model folders, or synthetic-45k")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--child", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child(args.child)
        return
    if not args.models:
        ap.error("give at least one model")
    work = Path(tempfile.mkdtemp(prefix="bench_kernels_"))
    print("| model | observations | kernels | warm solve s (median) | runs s | iterations | objective | solved by |")
    print("|---|---|---|---|---|---|---|---|")
    for model in args.models:
        if model == "synthetic-45k":
            from colmap_linf.colmap_io import write_reconstruction
            from colmap_linf.datasets.synthetic import make_scene

            path = work / "synthetic-45k"
            write_reconstruction(make_scene(num_frames=30, num_points=1500, outlier_ratio=0.05, seed=0).reconstruction,
                                 path, "bin", overwrite=True)
            model = str(path)
        runs: dict = {"c": [], "numba": [], "numpy": []}
        for _ in range(args.rounds):
            for kernels in runs:
                env = {**os.environ, "COLMAP_LINF_FAST_KERNELS": kernels,
                       "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
                p = subprocess.run([sys.executable, __file__, "--child", model], capture_output=True, text=True,
                                   env=env, check=True)
                runs[kernels].append(json.loads(p.stdout.strip().splitlines()[-1]))
        name = Path(model).parent.parent.name if Path(model).name == "0" else Path(model).name
        for kernels, rs in runs.items():
            secs = [r["seconds"] for r in rs]
            print(f"| {name} | {rs[0]['observations']} | {kernels} | {statistics.median(secs):.3f} | "
                  f"{', '.join(f'{s:.3f}' for s in secs)} | {rs[0]['iterations']} | {rs[0]['objective']:.10g} | "
                  f"{rs[0]['backend']} |", flush=True)


if __name__ == "__main__":
    main()
