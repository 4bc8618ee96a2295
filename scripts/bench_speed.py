#!/usr/bin/env python
"""Speed benchmark: the fast LP solver against Clarabel, HiGHS and pycolmap bundle adjustment.

For synthetic scenes of about 10k, 45k, 240k and 1M observations (every point
seen by every frame, 10% outliers, OPENCV camera) it measures, each size in
fresh subprocesses:

* ``clean`` child: read the model, ``clean --estimator l1`` with the default
  solver (fast), total time and peak memory (``ru_maxrss``) of the process;
* ``compare`` child: build the slack LP once, solve it with each backend
  (clarabel up to 240k, highs up to 45k), same objective check, and pycolmap
  bundle adjustment of the same model.

Writes ``speed.json`` and ``speed.md`` into ``--out`` (default results/speed)
and prints the table. ``--quick`` runs the 10k size only (~1 minute).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

# name -> (frames, points, track length): track -1 = every point in every frame (N = frames * points, dense
# frame coupling, expensive for BA too); "sparse" scenes have tracks of 5 images (BA-like sparsity)
SIZES = {
    "10k": (25, 400, -1),
    "45k": (150, 300, -1),
    "45k-sparse": (300, 9000, 5),
    "240k": (200, 1200, -1),
    "1M": (250, 4000, -1),
}
# real models from the shared data (name -> folder under data/)
REAL = {"tello-19.7k": "drone_indoor_tello/sparse/0", "kinect-55k": "kinect_indoor_handheld/sparse/0"}
CLARABEL_MAX = 240_000
HIGHS_MAX = 45_000


def _peak_mb() -> float:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _data_dir() -> Path | None:
    for d in (ROOT / ".." / "shared" / "data", Path("/work/shared/data")):
        if d.exists():
            return d
    return None


def _model_dir(work: Path, frames: int, points: int, track: int) -> Path:
    from colmap_linf.colmap_io import write_reconstruction
    from colmap_linf.colmap_io.synthetic import make_scene

    path = work / f"scene_{frames}_{points}" if track < 0 else work / f"scene_{frames}_{points}_t{track}"
    if not (path / "points3D.bin").exists():
        syn = make_scene(num_frames=frames, num_points=points, outlier_ratio=0.1, camera_model="OPENCV", seed=0,
                         track_length=track)
        write_reconstruction(syn.reconstruction, path, "bin", overwrite=True)
    return path


def child_clean(path: Path) -> dict:
    from colmap_linf.cleaning import CleanOptions, clean
    from colmap_linf.colmap_io import read_reconstruction

    t0 = time.perf_counter()
    rec = read_reconstruction(path)
    t_read = time.perf_counter() - t0
    c0 = time.process_time()
    res = clean(rec, CleanOptions(estimator="l1"))
    cpu = time.process_time() - c0
    comp = res.components[0]
    return {"read_s": t_read, "clean_s": res.timings["total"], "clean_cpu_s": cpu, "clean_timings": res.timings,
            "observations": res.counts["observations_before"], "outliers": res.num_removed_outliers,
            "iterations": comp.get("iterations"), "peak_mb": _peak_mb()}


def child_compare(path: Path, with_ba: bool, with_reference: bool = True, with_highs: bool = True) -> dict:
    import numpy as np

    from colmap_linf.cleaning import auto_sigma, noise_level
    from colmap_linf.colmap_io import read_reconstruction, scene_from_reconstruction
    from colmap_linf.colmap_io.ba_timing import bundle_adjust
    from colmap_linf.problem import build_residual_model, build_slack_lp
    from colmap_linf.scene import connected_components, subset
    from colmap_linf.solvers import SolverOptions, get_backend

    rec = read_reconstruction(path)
    t0 = time.perf_counter()
    full = scene_from_reconstruction(rec)
    # the LP clean() solves: far points out, largest component, busiest frame fixed, auto sigma
    sigma_px = auto_sigma(noise_level(full), 2 * full.num_observations)
    in_lp = (np.degrees(full.triangulation_angles()) >= 0.5)[full.obs_point]
    n, labels = connected_components(full, in_lp)
    big = int(np.argmax(np.bincount(labels[full.obs_frame][in_lp], minlength=n)))
    scene = subset(full, in_lp & (labels[full.obs_frame] == big)).scene
    ref = int(np.argmax(np.bincount(scene.obs_frame, minlength=scene.num_frames)))
    fixed = np.zeros(scene.num_frames, bool)
    fixed[ref] = True
    model = build_residual_model(scene, fixed, np.zeros((scene.num_frames, 3)))
    lp = build_slack_lp(model, sigma_px * scene.obs_norm_per_px)
    out = {"build_s": time.perf_counter() - t0, "observations": scene.num_observations, "solve": {}}
    N = scene.num_observations
    names = ["fast"] + (["clarabel"] if N <= CLARABEL_MAX else []) + (["highs"] if N <= HIGHS_MAX and with_highs
                                                                     else [])
    if not with_reference:
        names = ["fast"]
    for name in names:
        t, c = time.perf_counter(), time.process_time()
        r = get_backend(name).solve(lp, SolverOptions())
        out["solve"][name] = {"seconds": time.perf_counter() - t, "cpu_s": time.process_time() - c,
                              "objective": r.objective,
                              "status": r.status.value, "iterations": r.iterations, "backend": r.backend}
    if with_ba:
        c = time.process_time()
        ba = bundle_adjust(rec)
        out["ba_s"] = ba["seconds"]
        out["ba_cpu_s"] = time.process_time() - c
    return out


def run_child(kind: str, path: Path, with_ba: bool, with_reference: bool = True, with_highs: bool = True) -> dict:
    cmd = [sys.executable, __file__, "--child", kind, "--model", str(path)] + (["--ba"] if with_ba else [])
    cmd += ([] if with_reference else ["--no-reference"]) + ([] if with_highs else ["--no-highs"])
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if proc.returncode != 0:
        return {"error": proc.stderr.strip().splitlines()[-1] if proc.stderr.strip() else "failed"}
    return json.loads(proc.stdout.strip().splitlines()[-1])


def table(rows: list[dict]) -> str:
    head = ("| size | observations | read s | clean s (fast) | clean CPU s | fast solve s | fast solve CPU s "
            "| clarabel s | highs s | BA s | BA CPU s | clean/BA | clean/BA (CPU) | fast iters | peak MB (clean) "
            "| objective diff fast vs clarabel (rel.) |")
    lines = [head, "|" + "---|" * 16]

    def f(x, fmt="{:.2f}"):
        return fmt.format(x) if isinstance(x, (int, float)) else "-"

    for r in rows:
        c, m = r.get("clean", {}), r.get("compare", {})
        s = m.get("solve", {})
        fast, cla, hig = s.get("fast", {}), s.get("clarabel", {}), s.get("highs", {})
        ratio = c.get("clean_s") / m["ba_s"] if "ba_s" in m and "clean_s" in c else None
        ratio_cpu = c["clean_cpu_s"] / m["ba_cpu_s"] if "ba_cpu_s" in m and "clean_cpu_s" in c else None
        rel = None
        if "objective" in fast and "objective" in cla:
            # relative, or absolute when the optimum is ~0 (no outliers at this sigma)
            rel = abs(fast["objective"] - cla["objective"]) / max(abs(cla["objective"]), 1e-3)
        lines.append(f"| {r['size']} | {c.get('observations', m.get('observations', '-'))} | {f(c.get('read_s'))} "
                     f"| {f(c.get('clean_s'))} | {f(c.get('clean_cpu_s'))} | {f(fast.get('seconds'))} "
                     f"| {f(fast.get('cpu_s'))} | {f(cla.get('seconds'))} "
                     f"| {f(hig.get('seconds'))} | {f(m.get('ba_s'))} | {f(m.get('ba_cpu_s'))} | {f(ratio)} "
                     f"| {f(ratio_cpu)} | {fast.get('iterations', '-')} "
                     f"| {f(c.get('peak_mb'), '{:.0f}')} | {f(rel, '{:.1e}')} |")
    return "\n".join(lines)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(ROOT / "results" / "speed"), help="output folder")
    ap.add_argument("--quick", action="store_true", help="only the 10k scene (~1 minute)")
    ap.add_argument("--sizes", default=None, help="comma-separated subset of " + ",".join(list(SIZES) + list(REAL)))
    ap.add_argument("--no-ba-above", type=int, default=10**9, help="skip bundle adjustment above this many obs")
    ap.add_argument("--work", default=None, help="folder for the generated models (default: a temp folder)")
    ap.add_argument("--child", choices=["clean", "compare"], help=argparse.SUPPRESS)
    ap.add_argument("--model", help=argparse.SUPPRESS)
    ap.add_argument("--ba", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--no-reference", action="store_true", help="fast solver and BA only (no Clarabel / HiGHS)")
    ap.add_argument("--no-highs", action="store_true", help="no HiGHS reference (Clarabel only)")
    args = ap.parse_args()
    if args.child:
        fn = child_clean if args.child == "clean" else (
            lambda p: child_compare(p, args.ba, not args.no_reference, not args.no_highs))
        print(json.dumps(fn(Path(args.model))))
        return 0

    sizes = ["10k"] if args.quick else (args.sizes.split(",") if args.sizes else list(SIZES) + list(REAL))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(args.work) if args.work else Path(tmp)
        for name in sizes:
            if name in REAL:
                data = _data_dir()
                if data is None or not (data / REAL[name]).exists():
                    print(f"{name}: data not found, skipped")
                    continue
                path, row, n_obs = data / REAL[name], {"size": name, "model": REAL[name]}, 0
            else:
                frames, points, track = SIZES[name]
                path = _model_dir(work, frames, points, track)
                row = {"size": name, "frames": frames, "points": points, "track_length": track}
                n_obs = frames * (points if track < 0 else track)
            row["clean"] = run_child("clean", path, False)
            row["compare"] = run_child("compare", path, n_obs <= args.no_ba_above, not args.no_reference,
                                       not args.no_highs)
            rows.append(row)
            print(f"{name}: {json.dumps(row)}", flush=True)
            (out / "speed.json").write_text(json.dumps(rows, indent=2))
    md = table(rows)
    (out / "speed.md").write_text(md + "\n")
    print(md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
