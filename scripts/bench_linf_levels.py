#!/usr/bin/env python
"""Certified L-inf (`linf`, step 2 of `dk`) against pycolmap's default bundle adjustment, whole processes.

Cases (issue 15's speed targets):

* ``linf45``: ``colmap-linf clean --estimator linf`` on the synthetic 45,000-observation scene (30 frames x
  1,500 points, every point in every frame, 5% gross errors, OPENCV, seed 0);
* ``dk45``: ``clean --estimator dk --sigma 2`` on the same scene;
* ``ba45``: read, ``pycolmap.bundle_adjustment`` with its default options, write (the yardstick);
* ``dinkelbach45``: ``clean --estimator linf --linf-method dinkelbach`` on the same scene (its steps on
  ``fast`` since session 10);
* ``dino``: ``scripts/bench_dinosaur.py --estimators dk --no-baselines`` (its ``seconds`` column: the dk
  estimate on the imported VGG dinosaur, sigma 0.5 px); ``dino-linf``: the same with ``linf`` (blind);
  ``dino-dinkelbach``: ``linf`` with ``method="dinkelbach"``.

Each case runs in a fresh process, in ``--pairs`` alternating rounds (BA, linf, BA, dk, ...), so that every
ratio is taken against a BA run under the same load; the table gives medians. The ``clean`` reports give
the L-inf programs per backend and their iterations. Writes ``results.json`` and ``results.md`` into
``--out`` (default results/linf_levels).

Example:
    python scripts/bench_linf_levels.py --pairs 3
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _env() -> dict:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    # bytecode as an installed package has it: PYTHONDONTWRITEBYTECODE (set in this workplace's shells) made every
    # child compile colmap_linf's modules from source, 0.1-0.2 s per process (session 11)
    env.pop("PYTHONDONTWRITEBYTECODE", None)
    return env


def make_model(work: Path) -> Path:
    from colmap_linf.colmap_io import write_reconstruction
    from colmap_linf.datasets.synthetic import make_scene

    path = work / "scene_30x1500_o5"
    if not (path / "points3D.bin").exists():
        syn = make_scene(num_frames=30, num_points=1500, outlier_ratio=0.05, camera_model="OPENCV", seed=0)
        write_reconstruction(syn.reconstruction, path, "bin", overwrite=True)
    return path


BA_CHILD = """
import sys
from colmap_linf.colmap_io import read_reconstruction, write_reconstruction
from colmap_linf.benchmarks.baselines import default_bundle_adjustment
rec = read_reconstruction(sys.argv[1])
default_bundle_adjustment(rec)
write_reconstruction(rec, sys.argv[2], "bin", overwrite=True)
"""


def run(cmd: list[str]) -> float:
    t0 = time.perf_counter()
    subprocess.run(cmd, check=True, env=_env(), cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return time.perf_counter() - t0


def case(name: str, model: Path, work: Path) -> dict:
    out = work / f"out_{name}"
    if name == "ba45":
        return {"seconds": run([sys.executable, "-c", BA_CHILD, str(model), str(out)])}
    if name in ("dino", "dino-linf", "dino-dinkelbach"):
        est = "dk" if name == "dino" else "linf"
        dest = work / name
        opts = ["--options", json.dumps({"linf": {"method": "dinkelbach"}})] if name == "dino-dinkelbach" else []
        secs = run([sys.executable, str(ROOT / "scripts" / "bench_dinosaur.py"), "--estimators", est,
                    "--no-baselines", "--decision", "estimator", "--out", str(dest), "-q", *opts])
        runs = json.loads((dest / "dinosaur.json").read_text())["runs"][est]
        return {"seconds": runs["seconds"], "process_seconds": secs, "components": runs.get("programs", [])}
    report = work / f"report_{name}.json"
    extra = {"linf45": ["--estimator", "linf"], "dinkelbach45": ["--estimator", "linf", "--linf-method", "dinkelbach"],
             "dk45": ["--estimator", "dk", "--sigma", "2"]}[name]
    secs = run([sys.executable, "-c", "from colmap_linf.cli import main; main()", "clean", str(model), "-o", str(out),
                "--overwrite", "--report", str(report), *extra])
    rep = json.loads(report.read_text())
    comps = [c for c in rep.get("components", []) if c.get("status") == "solved"]
    from colmap_linf.benchmarks.dinosaur import PROGRAM_FIELDS  # the same figures as the dinosaur rows

    keep = (*PROGRAM_FIELDS, "gamma_lower", "gamma_upper")
    return {"seconds": secs, "components": [{k: c[k] for k in keep if k in c} for c in comps]}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "linf_levels")
    ap.add_argument("--pairs", type=int, default=3)
    ap.add_argument("--cases", default="linf45,dk45,dino")
    ap.add_argument("--work", type=Path, default=None, help="folder for the scene and the outputs [a temp dir]")
    args = ap.parse_args()
    work = args.work or Path(tempfile.mkdtemp(prefix="bench_linf_levels_"))
    work.mkdir(parents=True, exist_ok=True)
    model = make_model(work)
    cases = [c for c in args.cases.split(",") if c]
    rows: dict[str, list] = {c: [] for c in cases}
    ba: dict[str, list] = {c: [] for c in cases}
    loads = []
    for k in range(args.pairs):
        for c in cases:
            loads.append(os.getloadavg()[0])
            ba[c].append(case("ba45", model, work)["seconds"])
            r = case(c, model, work)
            rows[c].append(r)
            print(json.dumps({"round": k, "case": c, "ba45": ba[c][-1], **r}), flush=True)
    table = ["| case | median s | median BA s (same rounds) | median ratio to BA | runs s | L-inf programs, backends, "
             "iterations (last run) |", "|---|---|---|---|---|---|"]
    summary = {}
    for c in cases:
        secs = [r["seconds"] for r in rows[c]]
        ratios = [s / b for s, b in zip(secs, ba[c])]
        last = rows[c][-1].get("components", [])
        summary[c] = {"median_seconds": statistics.median(secs), "median_ba_seconds": statistics.median(ba[c]),
                      "median_ratio": statistics.median(ratios), "seconds": secs, "ba_seconds": ba[c],
                      "components": last}
        comp = "; ".join(", ".join(f"{k} {v}" for k, v in x.items() if k not in ("gamma_lower", "gamma_upper"))
                         for x in last) or "-"
        table.append(f"| {c} | {summary[c]['median_seconds']:.2f} | {summary[c]['median_ba_seconds']:.2f} | "
                     f"{summary[c]['median_ratio']:.2f} | {', '.join(f'{s:.2f}' for s in secs)} | {comp} |")
    meta = {"machine": platform.platform(), "cpus": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M:%S"),
            "load_1min_during": [round(v, 2) for v in loads], "pairs": args.pairs,
            "note": "dino: the dinosaur benchmark's own seconds column (the dk estimate); ratios for it are to the "
                    "45k BA of the same round and only show the load"}
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "results.json").write_text(json.dumps({"meta": meta, "cases": summary}, indent=1))
    md = (f"# Certified L-inf vs pycolmap default BA ({meta['date']}, load {min(loads):.1f}-{max(loads):.1f} "
          f"on {meta['cpus']} cores, {args.pairs} alternating rounds)\n\n" + "\n".join(table) + "\n")
    (args.out / "results.md").write_text(md)
    print(md)


if __name__ == "__main__":
    main()
