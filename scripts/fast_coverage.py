#!/usr/bin/env python
"""Which estimators' programs reach the ``fast`` solver, and which fall back to Clarabel.

Runs every registered estimator through ``colmap_linf.clean`` with ``solver="fast"`` on a synthetic scene and
records every solved program (the backend that actually solved it, its iterations and seconds) and the
"falling back to Clarabel" log lines. Measurement only: the recorder wraps the package's result check
(``colmap_linf.solvers._checked``), the solvers run unchanged.

Example:
    PYTHONPATH=$PWD taskset -c 1 python scripts/fast_coverage.py --frames 10 --points 300 --rig
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections import Counter
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's colmap_linf first

import colmap_linf.solvers as solvers  # noqa: E402
from colmap_linf.datasets.synthetic import make_scene  # noqa: E402
from colmap_linf.estimators import names as estimator_names  # noqa: E402
from colmap_linf.log import logger  # noqa: E402
from colmap_linf.pipeline.clean import clean  # noqa: E402
from colmap_linf.pipeline.options import CleanOptions  # noqa: E402

# estimators that need more than the model (pycolmap BA x-step): run with the numpy x-step, few iterations
EXTRA = {"prox": {"x_step": "numpy", "max_iterations": 50}, "sh-prox": {"x_step": "numpy", "max_iterations": 50}}


class _Fallbacks(logging.Handler):
    def __init__(self):
        super().__init__(logging.INFO)
        self.lines = []

    def emit(self, record):
        msg = record.getMessage()
        if "falling back to Clarabel" in msg:
            self.lines.append(msg)


def run(rec, name, extra, records, handler, sigma):
    records.clear()
    handler.lines.clear()
    t0 = time.perf_counter()
    try:
        clean(rec, CleanOptions(estimator=name, solver="fast", sigma=sigma, estimator_options=extra))
        error = None
    except Exception as exc:  # noqa: BLE001 - a measurement: report and go on
        error = f"{type(exc).__name__}: {exc}"
    seconds = time.perf_counter() - t0
    backends = Counter(r.backend for r in records)
    fast_iters = [r.iterations for r in records if r.backend == "fast"]
    by_backend = {b: round(sum(r.seconds for r in records if r.backend == b), 2) for b in backends}
    reasons = Counter(line.split(";")[0].replace("fast solver: ", "")[:90] for line in handler.lines)
    return {"programs": len(records), "backends": dict(backends), "fallbacks": len(handler.lines),
            "fallback_reasons": dict(reasons), "fast_iterations": sum(fast_iters), "solver_seconds": by_backend,
            "seconds": round(seconds, 2),
            "error": error}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--points", type=int, default=300)
    ap.add_argument("--sigma", default="2.0")
    ap.add_argument("--rig", action="store_true", help="also a two-camera rig scene (rig_scale)")
    ap.add_argument("--dinosaur", action="store_true", help="the VGG dinosaur (sigma 0.5 px) instead of synthetic")
    ap.add_argument("--estimator-options", default="{}", help='JSON {estimator: {option: value}}')
    ap.add_argument("--estimators", default=",".join(estimator_names()))
    ap.add_argument("--json", type=Path, default=None)
    a = ap.parse_args(argv)
    sigma = a.sigma if a.sigma == "auto" else float(a.sigma)

    records = []
    original = solvers._checked

    def recording(result, name, program, what):
        records.append(result)
        return original(result, name, program, what)

    solvers._checked = recording
    handler = _Fallbacks()
    logger.setLevel(logging.INFO)
    logger.addHandler(handler)

    extra_options = json.loads(a.estimator_options)
    if a.dinosaur:
        from colmap_linf.benchmarks.harness import data_root
        from colmap_linf.datasets import vgg

        data = vgg.read_dinosaur(data_root() / "vgg_dinosaur")
        scenes = {"dino": vgg.import_vgg(data, points="dlt")}
        sigma = 0.5
    else:
        scenes = {"plain": make_scene(num_frames=a.frames, num_points=a.points, outlier_ratio=0.1, seed=3)}
    if a.rig:
        scenes["rig"] = make_scene(num_frames=max(2, a.frames // 2), num_points=a.points, cameras_per_rig=2,
                                   outlier_ratio=0.1, camera_model="OPENCV", seed=5)
    out = {}
    for sname, syn in scenes.items():
        n = syn.reconstruction.compute_num_observations()
        for name in a.estimators.split(","):
            r = run(syn.reconstruction, name, {**EXTRA.get(name, {}), **extra_options.get(name, {})}, records,
                    handler, sigma)
            out[f"{sname}/{name}"] = r
            print(f"{sname:5s} ({n} obs) {name:8s} programs {r['programs']:4d} backends {r['backends']} "
                  f"fallbacks {r['fallbacks']} {r['fallback_reasons'] or ''} fast iters {r['fast_iterations']} "
                  f"solver s {r['solver_seconds']} "
                  f"{r['seconds']:.1f}s {r['error'] or ''}", flush=True)
    solvers._checked = original
    if a.json:
        a.json.write_text(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
