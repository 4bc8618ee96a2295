#!/usr/bin/env python
"""The per-process costs ``clean`` pays and a pycolmap bundle adjustment does not: fresh processes, alternating.

    python scripts/bench_fixed_costs.py --rounds 5 --out results/startup/fixed_costs.md
    python scripts/bench_fixed_costs.py --rounds 5 --kernels numba   # the numba fallback, for comparison

Each step is a fresh ``python -c`` process that does one more thing than the step before it (the interpreter;
``import pycolmap``; numpy and scipy.sparse; with ``--kernels numba`` also ``import numba`` and numba's first
call of a trivial cached function, which builds its typing and target registries; the imports of
``colmap_linf.pipeline.clean``; the first call of every kernel ``fast`` uses: the compiled extension's import,
or numba's cache loads), then the whole ``clean`` and pycolmap's default ``bundle_adjustment`` (read, adjust,
write) on the same model, all with ``COLMAP_LINF_FAST_KERNELS`` set to the kernels measured. Median over the
rounds; each step's cost is its median minus the previous step's. Timings are measured here, never asserted in
tests.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# a trivial cached numba function (its own module, so that numba can cache it)
TRIVIAL = "import numba\n@numba.njit(cache=True)\ndef f(x):\n    return x + 1.0\n"

# the kernels a default clean calls: one small fast solve (a 6-frame synthetic scene) loads each from the cache
KERNELS = """
import numpy as np
from colmap_linf.datasets.synthetic import make_scene
from colmap_linf.colmap_io import scene_from_reconstruction
from colmap_linf.problem import build_residual_model, build_slack_lp
from colmap_linf.solvers import SolverOptions, get_backend
syn = make_scene(num_frames=6, num_points=60, seed=1)
sc = scene_from_reconstruction(syn.reconstruction)
fixed = np.zeros(sc.num_frames, bool); fixed[0] = True
m = build_residual_model(sc, fixed, np.zeros((sc.num_frames, 3)))
get_backend("fast").solve(build_slack_lp(m, 2.0 * sc.obs_norm_per_px), SolverOptions())
"""

CLEAN_IMPORTS = "import colmap_linf.pipeline.clean, colmap_linf.cli.clean_cmd"

STEPS = {
    "c": [
        ("interpreter", "pass"),
        ("+ import pycolmap", "import pycolmap"),
        ("+ numpy, scipy.sparse", "import pycolmap, numpy, scipy.sparse"),
        ("+ colmap_linf.pipeline.clean", "import pycolmap, numpy, scipy.sparse; " + CLEAN_IMPORTS),
        ("+ fast's compiled kernels (one small solve)", "import pycolmap, numpy, scipy.sparse; " + CLEAN_IMPORTS
         + KERNELS),
    ],
    "numba": [
        ("interpreter", "pass"),
        ("+ import pycolmap", "import pycolmap"),
        ("+ numpy, scipy.sparse", "import pycolmap, numpy, scipy.sparse"),
        ("+ import numba", "import pycolmap, numpy, scipy.sparse, numba"),
        ("+ numba's first call (registries)", "import pycolmap, numpy, scipy.sparse, numba, trivial; trivial.f(1.0)"),
        ("+ colmap_linf.pipeline.clean", "import pycolmap, numpy, scipy.sparse, numba, trivial; trivial.f(1.0); "
                                         + CLEAN_IMPORTS),
        ("+ fast's numba kernels (one small solve)", "import pycolmap, numpy, scipy.sparse, numba, trivial; "
                                                     "trivial.f(1.0); " + CLEAN_IMPORTS + KERNELS),
    ],
}


def timed(cmd: list[str], env: dict) -> float:
    t = time.perf_counter()
    subprocess.run(cmd, env=env, check=True, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--model", default=str(ROOT.parent / "shared" / "data" / "table_ar_text" / "sparse" / "0"))
    ap.add_argument("--out", type=Path, default=None, help="also write the table (Markdown) here")
    ap.add_argument("--kernels", choices=sorted(STEPS), default="c", help="the kernels of fast (default: compiled)")
    args = ap.parse_args()
    steps = STEPS[args.kernels]
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        (tmp / "trivial.py").write_text(TRIVIAL)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(tmp), str(ROOT), os.environ.get("PYTHONPATH", "")]),
               "COLMAP_LINF_FAST_KERNELS": args.kernels}
        # bytecode as an installed package has it: PYTHONDONTWRITEBYTECODE (set in this workplace's shells) made every
        # child compile colmap_linf's modules from source, 0.1-0.2 s per process (session 11)
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        # os._exit: no interpreter teardown, as clean (colmap_linf.cli.teardown)
        runs = [(name, [sys.executable, "-c", code + "\nimport os; os._exit(0)"]) for name, code in steps]
        out = tmp / "out"
        runs.append(("colmap-linf clean (whole process)",
                     [sys.executable, "-m", "colmap_linf.cli", "clean", args.model, "-o", str(out), "--overwrite",
                      "-q"]))
        runs.append(("pycolmap default BA (read, adjust, write)",
                     [sys.executable, str(ROOT / "scripts" / "bench_speed.py"), "--child-ba", args.model,
                      str(tmp / "ba" / "out")]))
        (tmp / "ba").mkdir()
        for _, cmd in runs:  # once first: numba's cache for the trivial module and the kernels
            timed(cmd, env)
        times: dict[str, list[float]] = {name: [] for name, _ in runs}
        for _ in range(args.rounds):
            for name, cmd in runs:
                shutil.rmtree(tmp / "ba" / "out", ignore_errors=True)
                times[name].append(timed(cmd, env))
    med = {name: statistics.median(ts) for name, ts in times.items()}
    lines = [f"model: {args.model}; kernels {args.kernels}; {args.rounds} alternating rounds of fresh processes, "
             f"median wall s (the steps "
             f"end with os._exit, as clean does); load {os.getloadavg()[0]:.2f} after", "",
             "| step | median s | this step s | runs (sorted) |", "|---|---|---|---|"]
    prev = 0.0
    for i, (name, _) in enumerate(runs):
        step = med[name] - prev if i < len(steps) else None
        prev = med[name] if i < len(steps) else prev
        sorted_runs = ", ".join(f"{t:.2f}" for t in sorted(times[name]))
        lines.append(f"| {name} | {med[name]:.2f} | {'' if step is None else f'{step:.2f}'} | {sorted_runs} |")
    text = "\n".join(lines)
    print(text)
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
