#!/usr/bin/env python
"""Time ``prox`` (Algorithm 1 of 002_...) against L-inf LP bisection on the same scenes (the paper's Table 1).

For synthetic scenes of increasing size (no outliers, 0.5 px noise), build the
known-rotation residual model (reference frame fixed), then solve
``min max_p ||r_p||_inf`` (pixels) with

* ``bisection``: LP feasibility bisection (Clarabel), ``colmap_linf.problem.linf_reference``;
* ``prox-ba``: Algorithm 1 with the pycolmap BA x-step (rotations + intrinsics constant);
* ``prox-gn``: Algorithm 1 with the numpy Gauss-Newton x-step.

Gugat / Dinkelbach lives on the ``linf`` branch; once merged, add it here
(``--with-linf`` is reserved for that). Writes ``results.json`` and
``results.md`` into ``--out``.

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

from colmap_linf.colmap_io import scene_from_reconstruction
from colmap_linf.colmap_io.refine import make_ba_x_step
from colmap_linf.colmap_io.synthetic import make_scene
from colmap_linf.estimators.prox import ProxOptions, input_theta, prox_linf
from colmap_linf.problem import build_residual_model
from colmap_linf.problem.linf_reference import linf_bisection, max_scaled_error
from colmap_linf.solvers import get_backend


def run_scene(frames: int, points: int, seed: int, solvers: list[str], max_iterations: int) -> dict:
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
        for name in ("prox-ba", "prox-gn"):
            if name in row:
                row[name]["time_ratio_vs_bisection"] = row[name]["seconds"] / row["bisection"]["seconds"]
                row[name]["max_ratio_vs_bisection"] = row[name]["max_px"] / row["bisection"]["max_px"]
    return row


def markdown(rows: list[dict], solvers: list[str]) -> str:
    lines = ["| frames | points | observations | " + " | ".join(f"{s} s (max px)" for s in solvers)
             + " | prox-ba / bisection time | prox-ba / bisection max |",
             "|---" * (3 + len(solvers) + 2) + "|"]
    for r in rows:
        cells = [f"{r[s]['seconds']:.2f} ({r[s]['max_px']:.4f})" if s in r else "-" for s in solvers]
        ba = r.get("prox-ba", {})
        lines.append(f"| {r['frames']} | {r['points']} | {r['observations']} | " + " | ".join(cells)
                     + f" | {ba.get('time_ratio_vs_bisection', float('nan')):.2f}"
                     + f" | {ba.get('max_ratio_vs_bisection', float('nan')):.4f} |")
    lines.append("")
    lines.append("prox iterations / stop: " + "; ".join(
        f"{r['observations']} obs: " + ", ".join(f"{s} {r[s]['iterations']} ({r[s]['stop']})"
                                               for s in ("prox-ba", "prox-gn") if s in r) for r in rows))
    return "\n".join(lines) + "\n"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("results/linf_solvers"))
    ap.add_argument("--quick", action="store_true", help="two small scenes, about a minute")
    ap.add_argument("--solvers", default="bisection,prox-ba,prox-gn")
    ap.add_argument("--max-iterations", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    sizes = [(6, 60), (8, 100)] if args.quick else [(8, 200), (12, 600), (16, 1200)]
    solvers = [s for s in args.solvers.split(",") if s]
    rows = []
    for frames, points in sizes:
        row = run_scene(frames, points, args.seed, solvers, args.max_iterations)
        print(json.dumps(row))
        rows.append(row)
    args.out.mkdir(parents=True, exist_ok=True)
    meta = {"machine": platform.platform(), "python": platform.python_version(), "quick": args.quick,
            "note": "synthetic scenes, 0.5 px noise, no outliers; max error in pixels (L-inf per coordinate)"}
    (args.out / "results.json").write_text(json.dumps({"meta": meta, "rows": rows}, indent=1))
    (args.out / "results.md").write_text("# prox vs L-inf bisection\n\n" + markdown(rows, solvers))
    print(markdown(rows, solvers))


if __name__ == "__main__":
    main()
