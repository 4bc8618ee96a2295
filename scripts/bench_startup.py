#!/usr/bin/env python
"""Whole-process wall time of ``clean`` on a small model for several code trees, alternating.

    python scripts/bench_startup.py --rounds 5 before=/tmp/tree_before after=.

Each ``NAME=PATH`` runs ``python -m colmap_linf.cli clean MODEL -o OUT --overwrite -q`` in a fresh process
with ``PYTHONPATH=PATH`` (a checkout or a ``git archive`` of one: its own numba cache, so run each tree once
first if its cache is cold). The trees take turns within each round; prints every run with the 1-minute load
average before it, then the median, min and max per tree. Timings are measured here, never asserted in tests.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("trees", nargs="+", help="NAME=PATH of a code tree (PATH goes to PYTHONPATH)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--model", default=str(ROOT.parent / "shared" / "data" / "table_ar_text" / "sparse" / "0"))
    args = ap.parse_args()
    trees = dict(t.split("=", 1) for t in args.trees)
    model = str(Path(args.model).resolve())
    times: dict[str, list[float]] = {name: [] for name in trees}
    with tempfile.TemporaryDirectory() as out:
        cmd = [sys.executable, "-m", "colmap_linf.cli", "clean", model, "-o", str(Path(out) / "model"), "--overwrite",
               "-q"]
        print("command:", " ".join(cmd[1:]), flush=True)
        for r in range(args.rounds):
            for name, path in trees.items():
                env = dict(os.environ, PYTHONPATH=str(Path(path).resolve()))
                load = os.getloadavg()[0]
                t = time.perf_counter()
                # not cwd=ROOT: `python -m` puts the working directory first on sys.path, which would import
                # this checkout's package whatever PYTHONPATH says
                subprocess.run(cmd, env=env, check=True, cwd=out)
                dt = time.perf_counter() - t
                times[name].append(dt)
                print(f"round {r + 1} {name:8s} {dt:.3f} s  load {load:.2f}", flush=True)
    for name, ts in times.items():
        print(f"{name:8s} median {statistics.median(ts):.3f} s  min {min(ts):.3f}  max {max(ts):.3f}  ({len(ts)} runs)")


if __name__ == "__main__":
    main()
