#!/usr/bin/env python
"""Quality loss of partitioned cleaning against unpartitioned cleaning.

For each scene: inject gross outliers (synthetic scenes: pycolmap's
synthesizer + the paper's offsets; real models from ../shared/data: the same
offsets on 10% of the observations), clean it once unpartitioned
(``clean``) and then partitioned (``clean_partitioned``) with every merge
rule and final pass. Reported per run: recall and false-positive rate on the
injected outliers, median camera-centre error relative to the median
centre-to-centroid distance (synthetic: against the truth; real: against
the unpartitioned result, since there is no truth), median reprojection
error of the kept observations, seconds.

Writes ``results/partition/partition.json`` and ``partition.md``.

Example:
    python scripts/bench_partition.py --quick
    python scripts/bench_partition.py --real drone_indoor_tello,table_ar_text
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from colmap_linf import RemovalReason, colmap_io
from colmap_linf.datasets.synthetic import make_scene
from colmap_linf.datasets.testbeds import corrupt_observations
from colmap_linf.pipeline.clean import clean
from colmap_linf.pipeline.options import CleanOptions
from colmap_linf.pipeline.partition import PartitionOptions, clean_partitioned

ROOT = Path(__file__).resolve().parents[1]


def data_root() -> Path:
    p = ROOT / ".." / "shared" / "data"
    return p if p.exists() else Path("/work/shared/data")


def quality(result, outliers, ref_centers, input_centers) -> dict:
    truth = set(map(tuple, outliers.tolist()))
    removed = set(map(tuple, result.removed[result.removed_reason == RemovalReason.OUTLIER][:, :2].tolist()))
    n_obs = result.counts["observations_before"]
    sc = colmap_io.scene_from_reconstruction(result.reconstruction)
    C = sc.frame_centers()
    extent = float(np.median(np.linalg.norm(ref_centers - ref_centers.mean(axis=0), axis=1)))
    return {
        "recall": len(removed & truth) / max(len(truth), 1),
        "fp_rate": len(removed - truth) / max(n_obs - len(truth), 1),
        "false_positives": len(removed - truth),
        "centre_err_rel": float(np.median(np.linalg.norm(C - ref_centers, axis=1)) / extent),
        "centre_err_input_rel": float(np.median(np.linalg.norm(C - input_centers, axis=1)) / extent),
        "reproj_median_px": result.after.median,
        "seconds": result.timings["total"],
    }


def run_scene(name, rec, outliers, truth_centers, sigma, max_frames, modes) -> list[dict]:
    opts = CleanOptions(sigma=sigma)
    inp = colmap_io.scene_from_reconstruction(rec).frame_centers()
    t0 = time.perf_counter()
    full = clean(rec, opts)
    full_centers = colmap_io.scene_from_reconstruction(full.reconstruction).frame_centers()
    ref = truth_centers if truth_centers is not None else full_centers
    rows = [{"scene": name, "mode": "unpartitioned", "clusters": 1,
             **quality(full, outliers, ref, inp), "wall_s": time.perf_counter() - t0}]
    print(rows[-1], flush=True)
    for rule, final in modes:
        t0 = time.perf_counter()
        part = clean_partitioned(rec, opts, PartitionOptions(max_frames=max_frames, merge_rule=rule,
                                                             final_pass=final))
        rows.append({"scene": name, "mode": f"{rule}/{final}",
                     "clusters": part.estimator_info["partition"]["clusters"],
                     **quality(part, outliers, ref, inp), "wall_s": time.perf_counter() - t0})
        print(rows[-1], flush=True)
    for r in rows:
        r["reference"] = "truth" if truth_centers is not None else "unpartitioned"
    return rows


def to_markdown(rows) -> str:
    head = ["scene", "mode (rule/final)", "clusters", "recall", "FP rate", "centre err (rel.)", "ref.",
            "centre err vs input", "reproj med px", "s"]
    out = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        out.append(f"| {r['scene']} | {r['mode']} | {r['clusters']} | {r['recall']:.4f} | {r['fp_rate']:.4f} | "
                   f"{r['centre_err_rel']:.2e} | {r['reference']} | {r['centre_err_input_rel']:.2e} | "
                   f"{r['reproj_median_px']:.3f} | "
                   f"{r['seconds']:.1f} |")
    return "\n".join(out)


def main(quick: bool, real: list[str], out: Path) -> None:
    rows = []
    modes = [("track", "ba"), ("all", "ba")]
    if not quick:
        modes += [("any", "ba"), ("track", "lp"), ("track", "none")]
    synth = [("synthetic_16f", 16, 300, 6)] if quick else [("synthetic_24f", 24, 600, 8),
                                                          ("synthetic_40f", 40, 500, 12)]
    for name, frames, points, max_frames in synth:
        s = make_scene(num_frames=frames, num_points=points, outlier_ratio=0.1, seed=3)
        truth = colmap_io.scene_from_reconstruction(s.truth).frame_centers()
        rows += run_scene(name, s.reconstruction, s.outliers, truth, 2.0, max_frames, modes)
    for name in real:
        rec = colmap_io.read_reconstruction(data_root() / name / "sparse" / "0")
        rec, outliers = corrupt_observations(rec, 0.1, 20.0, seed=1)
        n = len(rec.reg_frame_ids())
        rows += run_scene(name, rec, outliers, None, "auto", max(8, n // 3), modes)
    out.mkdir(parents=True, exist_ok=True)
    (out / "partition.json").write_text(json.dumps(rows, indent=1))
    md = to_markdown(rows)
    (out / "partition.md").write_text(md + "\n")
    print(md)


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="One small synthetic scene and table_ar_text.")
    ap.add_argument("--real", default=None, help="Comma-separated model names in ../shared/data.")
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "partition")
    a = ap.parse_args()
    real = a.real.split(",") if a.real else (["table_ar_text"] if a.quick else
                                             ["table_ar_text", "drone_indoor_tello", "bridge_drone_outdoor"])
    main(a.quick, [r for r in real if r], a.out)
