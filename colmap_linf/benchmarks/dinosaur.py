"""Dinosaur experiment (Dalalyan & Keriven, section 7.1): outlier removal on the VGG dinosaur tracks.

The paper: Dalalyan & Keriven, "Robust estimation for an inverse problem arising in multiview geometry",
J. Math. Imaging Vision.

The VGG data is imported (exact skew-free PINHOLE remapping, DLT points), then
every estimator in the list cleans it with sigma = 0.5 px and the paper's rule
(outlier when slack/depth > sigma/4; a point goes when fewer than two
observations are left). Reported: removed image points and scene points, max
reprojection error after cleaning (in the PINHOLE pixels and in the original
image pixels, i.e. through the original K with its skew), time; the paper's
figures beside. COLMAP's filter (BA + 4 px / 1.5 deg) runs as a baseline.

Note: the estimators use one sigma per observation in normalized units, sigma
px x the mean of the x/y pixel scales; the dinosaur's K has fx = 2292, fy =
3218, so in original pixels the L-inf tube is 0.86 sigma wide in x and 1.20
sigma in y (the paper thresholded raw pixel residuals).

Example:
    python scripts/bench_dinosaur.py --out results
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ..colmap_io import scene_from_reconstruction
from ..datasets import vgg
from . import baselines
from .harness import ALL_ESTIMATORS, data_root, markdown_table, split_estimators, write_outputs
from .runner import run_estimator

PAPER = {
    "l1": {"removed_image_points": 1306, "removed_scene_points": 297, "max_error_px": 0.62, "time": "1x"},
    "sh": {"removed_image_points": ">1500 (stop rule)", "max_error_px": 1.33, "cycles": 53, "time": "~50x l1"},
    "linf": {"max_error_px": 63.0, "note": "blind L-inf, no outlier removal"},
    "kk": {"note": "m = 1306 (the number l1 removes)"},
}

# the paper's settings: Sim-Hartley stops once more than 1,500 image points are removed; K-K is given m = 1,306
DINOSAUR_OPTIONS = {"sh": {"max_removed": 1500}, "kk": {"num_outliers": 1306}}


def original_pixel_errors(rec, views: vgg.PinholeViews, norm: str = "2") -> np.ndarray:
    """(N,) reprojection errors in the original image pixels: K (with skew) applied to normalized residuals.

    ``norm`` "2" (Euclidean) or "inf" (largest coordinate, the paper's L-inf error).
    """
    scene = scene_from_reconstruction(rec)
    r, z = scene.normalized_residuals()
    view = scene.image_ids[scene.obs_image] - 1
    Kxy = views.K[view][:, :2, :2]
    d = np.einsum("nab,nb->na", Kxy, r)
    e = np.linalg.norm(d, axis=1) if norm == "2" else np.abs(d).max(axis=1)
    e[z <= 0] = np.inf
    return e


# the solver figures each solved component records (components[*] of the report), kept per estimator run
PROGRAM_FIELDS = ("backend", "programs", "linf_programs", "slack_lps", "fast_undecided", "support_certified",
                  "step_witness", "dinkelbach_steps", "dinkelbach_unsolved", "clarabel_programs", "fast_iterations",
                  "iterations")


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--estimators", default=",".join(ALL_ESTIMATORS))
    ap.add_argument("--sigma", type=float, default=0.5)
    ap.add_argument("--limit-tracks", type=int, default=None, help="use only the first N tracks (smoke tests)")
    ap.add_argument("--no-baselines", action="store_true")
    ap.add_argument("--quick", action="store_true", help="l1 and the COLMAP filter only")
    ap.add_argument("--options", default=None,
                    help='JSON {estimator: {option: value}} over the paper settings, '
                         'e.g. \'{"sh": {"support_tol": 1e-4}}\'')
    ap.add_argument("--out-name", default=None, help="output file stem [dinosaur]")
    ap.add_argument("--decision", default="estimator", choices=["estimator", "refit"],
                    help="who decides: the estimator's own rule (the paper's protocol) or the refit stage "
                         "(clean's default) [estimator]")
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    if a.out_name is None:
        a.out_name = "dinosaur"
    est_options = {k: dict(v) for k, v in DINOSAUR_OPTIONS.items()}
    for k, v in (json.loads(a.options) if a.options else {}).items():
        est_options.setdefault(k, {}).update(v)
    data = vgg.read_dinosaur(data_root(a.data) / "vgg_dinosaur")
    if a.limit_tracks:
        keep = data.obs_track < a.limit_tracks
        data.obs_view, data.obs_point2D, data.obs_track = data.obs_view[keep], data.obs_point2D[keep], \
            data.obs_track[keep]
        data.num_tracks = a.limit_tracks
    imp = vgg.import_vgg(data, points="dlt")
    rec = imp.reconstruction
    n_obs, n_pts = rec.compute_num_observations(), rec.num_points3D()
    names = ["l1"] if a.quick else a.estimators.split(",")
    avail, missing = split_estimators(names)
    e0 = original_pixel_errors(rec, imp.views)
    rows, runs = [], {}
    e0i = original_pixel_errors(rec, imp.views, "inf")
    rows.append(["input (DLT points)", "-", "-", n_obs, n_pts, float(np.max(e0i)), float(np.max(e0)), None, None,
                 None, ""])
    for name in avail:
        r = run_estimator(rec, name, a.sigma, est_options.get(name), decision=a.decision)
        if "error" in r:
            runs[name] = {"error": r["error"]}
            rows.append([name, "error", "", "", "", None, None, None, None, r["seconds"], r["error"][:60]])
            continue
        res = r["result"]
        e_orig = original_pixel_errors(r["reconstruction"], imp.views)
        e_inf = original_pixel_errors(r["reconstruction"], imp.views, "inf")
        runs[name] = {
            "removed_image_points": res.counts["observations_before"] - res.counts["observations_after"],
            "removed_outliers": res.counts["removed_outliers"],
            "removed_scene_points": res.counts["removed_points"],
            "max_error_px_pinhole": res.after.max, "max_error_px_original": float(np.max(e_orig)),
            "median_error_px_original": float(np.median(e_orig)),
            "max_linf_error_px_original": float(np.max(e_inf)),
            "seconds": r["seconds"], "cycles": r["cycles"], "far_points": res.counts["far_points"],
            "estimator_options": r["estimator_options"], "paper": PAPER.get(name),
            "programs": [{k: c[k] for k in PROGRAM_FIELDS if k in c} for c in res.components
                         if c.get("status") == "solved"],  # per solved component: who solved what
        }
        p = PAPER.get(name, {})
        rows.append([name, runs[name]["removed_image_points"], runs[name]["removed_scene_points"],
                     res.counts["observations_after"], res.counts["points_after"],
                     runs[name]["max_linf_error_px_original"], runs[name]["max_error_px_original"],
                     res.after.max, r["cycles"], r["seconds"],
                     ", ".join(f"{k} {v}" for k, v in p.items())])
    if not a.no_baselines:
        b = baselines.colmap_filter(rec)
        e_b = original_pixel_errors(b.reconstruction, imp.views)
        e_bi = original_pixel_errors(b.reconstruction, imp.views, "inf")
        runs["colmap_filter"] = {"removed_image_points": int(n_obs - b.reconstruction.compute_num_observations()),
                                 "removed_scene_points": int(n_pts - b.reconstruction.num_points3D()),
                                 "max_error_px_original": float(np.max(e_b)),
                                 "max_linf_error_px_original": float(np.max(e_bi)), "seconds": b.seconds}
        rows.append(["COLMAP BA + filter (4 px, 1.5 deg)", runs["colmap_filter"]["removed_image_points"],
                     runs["colmap_filter"]["removed_scene_points"], b.reconstruction.compute_num_observations(),
                     b.reconstruction.num_points3D(), float(np.max(e_bi)), float(np.max(e_b)), None, None,
                     b.seconds,
                     "BA refines poses too (not a known-rotation method)"])
    md = [f"## Dinosaur (Dalalyan & Keriven, section 7.1), sigma = {a.sigma} px\n",
          f"Input: {n_pts:,} scene points, {n_obs:,} image points (paper: 4,983 / 16,432).\n",
          markdown_table(["method", "removed image pts", "removed scene pts", "image pts left", "scene pts left",
                          "max L-inf err px", "max L2 err px",
                          "max L2 err px (PINHOLE)", "cycles", "seconds", "paper"], rows)]
    if missing:
        md.append(f"\nNot run (estimator not registered yet): {', '.join(missing)}.")
    md.append("\nErrors in the original image pixels (through the original K with skew) unless marked PINHOLE; "
              "L-inf = largest coordinate (the paper's RE), L2 = Euclidean.")
    md.append("\nPaper: l1 removes 1,306 image points and 297 scene points, max error 0.62 px; Sim-Hartley "
              "1.33 px after 53 cycles, ~50x the time; blind L-inf max error 63 px.")
    out = {"sigma_px": a.sigma, "input": {"image_points": n_obs, "scene_points": n_pts}, "runs": runs,
           "skipped": missing, "paper": PAPER, "quick": a.quick}
    write_outputs(a.out, a.out_name, out, "\n".join(md), quiet=a.quiet)
    return out


if __name__ == "__main__":
    main()
