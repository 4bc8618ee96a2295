#!/usr/bin/env python
"""Time ``prox`` (Algorithm 1 of Eriksson & Isaksson, CVPR 2014) against L-inf LP bisection on the same scenes
(the paper's Table 1).

For synthetic scenes of increasing size (no outliers, 0.5 px noise), build the
known-rotation residual model (reference frame fixed), then solve
``min max_p ||r_p||_inf`` (pixels) with

* ``bisection``: LP feasibility bisection (Clarabel), ``colmap_linf.benchmarks.linf_reference``;
* ``prox-ba``: Algorithm 1 with the pycolmap BA x-step (rotations + intrinsics constant);
* ``prox-gn``: Algorithm 1 with the numpy Gauss-Newton x-step;
* ``linf-bisection`` / ``linf-dinkelbach``: the registered ``linf`` estimator
  (certified bracket [gamma_lower, gamma_upper], gap 1e-3 px) with the given LP
  backend (``--backend``, default ``fast``), methods "bisection" and "dinkelbach".

Writes ``results.json`` and ``results.md`` into ``--out``.

Example:
    python scripts/bench_linf_solvers.py --quick
    python scripts/bench_linf_solvers.py --out results/linf_solvers
"""

from __future__ import annotations

import argparse
import json
import platform
import sys  # noqa: E402,I001
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's colmap_linf

from colmap_linf.benchmarks.linf_reference import linf_bisection, max_scaled_error
from colmap_linf.colmap_io import scene_from_reconstruction
from colmap_linf.colmap_io.bundle_adjustment import make_ba_x_step
from colmap_linf.datasets.synthetic import make_scene
from colmap_linf.estimators.linf import LinfOptions, estimate_linf
from colmap_linf.estimators.proximal_splitting import ProxOptions, input_theta, prox_linf
from colmap_linf.problem import build_residual_model
from colmap_linf.solvers import SolverOptions, get_backend


def run_scene(frames: int, points: int, seed: int, solvers: list[str], max_iterations: int,
              backend: str = "fast") -> dict:
    s = make_scene(num_frames=frames, num_points=points, outlier_ratio=0.0, seed=seed)
    sc = scene_from_reconstruction(s.reconstruction)
    fixed = np.zeros(sc.num_frames, bool)
    fixed[0] = True
    model = build_residual_model(sc, fixed, np.zeros((sc.num_frames, 3)))
    th0 = input_theta(sc, model, 0)
    scale = sc.obs_norm_per_px
    row = {"frames": frames, "points": sc.num_points, "observations": sc.num_observations,
           "initial_max_px": max_scaled_error(model, th0, scale)}
    if "bisection" in solvers:
        b = linf_bisection(model, scale, get_backend("clarabel"))
        row["bisection"] = {"seconds": b.seconds, "max_px": b.upper, "lower_px": b.lower, "lps": b.lps}
    for name in ("linf-bisection", "linf-dinkelbach"):
        if name not in solvers:
            continue
        t0 = time.perf_counter()
        e = estimate_linf(model, np.ones(sc.num_observations), LinfOptions(method=name.split("-")[1]),
                          get_backend(backend), SolverOptions(), px_per_norm=1.0 / scale)
        row[name] = {"seconds": time.perf_counter() - t0, "max_px": max_scaled_error(model, e.theta, scale),
                     "lower_px": e.info["gamma_lower"], "programs": e.info["programs"], "backend": backend}
    for name, xs in (("prox-ba", "pycolmap"), ("prox-gn", "numpy")):
        if name not in solvers:
            continue
        t0 = time.perf_counter()
        step = make_ba_x_step(s.reconstruction, sc, model, 0) if xs == "pycolmap" else None
        setup = time.perf_counter() - t0
        r = prox_linf(model, scale, th0, ProxOptions(x_step=xs, max_iterations=max_iterations), step)
        row[name] = {"seconds": r.seconds + setup, "setup_seconds": setup, "x_step_seconds": r.x_step_seconds,
                     "max_px": r.max_error, "iterations": r.iterations, "stop": r.stop}
    if "bisection" in row:
        for name in ("prox-ba", "prox-gn", "linf-bisection", "linf-dinkelbach"):
            if name in row:
                row[name]["time_ratio_vs_bisection"] = row[name]["seconds"] / row["bisection"]["seconds"]
                row[name]["max_ratio_vs_bisection"] = row[name]["max_px"] / row["bisection"]["max_px"]
    return row


def markdown(rows: list[dict], solvers: list[str]) -> str:
    ratios = [s for s in solvers if s != "bisection"] if "bisection" in solvers else []
    lines = ["| frames | points | observations | " + " | ".join(f"{s} s (max px)" for s in solvers)
             + "".join(f" | {s} / bisection time" for s in ratios) + " |",
             "|---" * (3 + len(solvers) + len(ratios)) + "|"]
    for r in rows:
        cells = [f"{r[s]['seconds']:.2f} ({r[s]['max_px']:.4f})" if s in r else "-" for s in solvers]
        lines.append(f"| {r['frames']} | {r['points']} | {r['observations']} | " + " | ".join(cells)
                     + "".join(f" | {r.get(s, {}).get('time_ratio_vs_bisection', float('nan')):.2f}"
                               for s in ratios) + " |")
    lines.append("")
    lines.append("prox iterations / stop: " + "; ".join(
        f"{r['observations']} obs: " + ", ".join(f"{s} {r[s]['iterations']} ({r[s]['stop']})"
                                               for s in ("prox-ba", "prox-gn") if s in r) for r in rows))
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("results/linf_solvers"))
    ap.add_argument("--quick", action="store_true", help="two small scenes, about a minute")
    ap.add_argument("--solvers", default="bisection,linf-bisection,linf-dinkelbach,prox-ba,prox-gn")
    ap.add_argument("--backend", default="fast", help="LP backend of the linf estimator [fast]")
    ap.add_argument("--sizes", default=None, help="frames x points list, e.g. 8x200,12x600 [8x200,12x600,16x1200]")
    ap.add_argument("--max-iterations", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    sizes = [(6, 60), (8, 100)] if args.quick else [(8, 200), (12, 600), (16, 1200)]
    if args.sizes:
        sizes = [tuple(int(v) for v in z.split("x")) for z in args.sizes.split(",")]
    solvers = [s for s in args.solvers.split(",") if s]
    rows = []
    for frames, points in sizes:
        row = run_scene(frames, points, args.seed, solvers, args.max_iterations, args.backend)
        print(json.dumps(row))
        rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.platform(), "backend": args.backend, "python": platform.python_version(),
            "quick": args.quick,
            "note": "synthetic scenes, 0.5 px noise, no outliers; max error in pixels (L-inf per coordinate)"}
    (args.out / "results.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    (args.out / "results.md").write_text("# prox vs L-inf LP solvers\n\n" + markdown(rows, solvers))
    print(markdown(rows, solvers))


if __name__ == "__main__":
    main()
