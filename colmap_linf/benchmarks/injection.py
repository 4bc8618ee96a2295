"""Outlier injection (Dalalyan & Keriven, section 7.2 / Table 1 protocol) on the model house and a corridor scene.

The paper: Dalalyan & Keriven, "Robust estimation for an inverse problem arising in multiview geometry",
J. Math. Imaging Vision.

Scenes:
* ``corridor``: synthetic, the size of the paper's clean corridor (11 frames,
  740 points, ~3,800 measurements, forward motion, Gaussian noise 0.15 px so
  that the clean data fits a 1 px tube like the paper's cleaned corridor).
* ``model_house``: the VGG model house, ground-truth cameras (from the P's) and
  points; measurements = the real matched corners, minus the 18 with a
  ground-truth reprojection error above 2 px (the paper also removed the
  outliers before injecting).

Per repetition (fixed seeds): S measurements are chosen and each coordinate
moves by zeta = sign * (a + Exp(1)) px (a in {5, 10}; S in {20, 200, 500,
1000}, capped at a quarter of the measurements). The corrupted model has the
true rotations and translations and DLT-triangulated points (what the COLMAP
baselines start from; the LP estimators do not use them). Every estimator
cleans it with sigma = 1 px; TP / FP count the observations classified as
outliers against the injected ones; accuracy = the largest camera-centre error
after centring and scaling both centre sets to unit mean distance (paper).
Baselines: COLMAP BA + filter (4 px, 1.5 deg) and GLOMAP positioning + BA +
filter (TP / FP over all observations they remove).

Example:
    python scripts/bench_injection.py --out results --repetitions 10
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..colmap_io import apply_solution, image_centers_by_id, scene_from_reconstruction
from ..datasets import vgg
from ..datasets.synthetic import array_scene_reconstruction, corridor_scene, perturb_observations
from . import baselines
from .harness import (
    camera_accuracy,
    data_root,
    markdown_table,
    mean_std,
    split_estimators,
    write_outputs,
)
from .runner import keys, run_estimator

# Table 1 of Dalalyan & Keriven: (a, S) -> our procedure (TP, FP, accuracy) and SH (TP, FP, accuracy, cycles), means
PAPER = {
    (5, 20): ((19.2, 12.8, .016), (16.7, 40.4, .079, 3.7)),
    (5, 200): ((192.1, 197.2, .018), (192.4, 225.9, .050, 15.2)),
    (5, 500): ((474.6, 747.9, .049), (490.9, 537.3, .013, 28.8)),
    (5, 1000): ((935.5, 1186.9, .173), (972.1, 1061.1, .012, 46.0)),
    (10, 20): ((19.3, 30.4, .013), (17.2, 37.1, .131, 3.9)),
    (10, 200): ((192.7, 672.0, .024), (192.7, 210.7, .011, 15.5)),
    (10, 500): ((484.0, 1252.8, .080), (492.5, 534.36, .014, 32.6)),
    (10, 1000): ((966.4, 1541.0, .211), (976.4, 1056.8, .010, 53.5)),
}
BASELINES = ("colmap_filter", "colmap_filter_no_angle", "glomap")


class Base:
    """One clean scene: a pycolmap model with true poses, its observation keys and the true centres."""

    def __init__(self, name: str, rec, true_centers: dict):
        self.name = name
        self.rec = rec
        self.scene = scene_from_reconstruction(rec)
        s = self.scene
        self.pairs = np.stack([s.image_ids[s.obs_image], s.obs_point2D_idx], axis=1)
        self.true_centers = true_centers  # image_id -> centre

    def corrupted(self, S: int, a: float, rng: np.random.Generator):
        """(model with S corrupted measurements and DLT points, (S, 2) corrupted pairs)."""
        s = self.scene
        idx = np.sort(rng.choice(s.num_observations, size=S, replace=False))
        off = rng.choice([-1.0, 1.0], size=(S, 2)) * (a + rng.exponential(1.0, size=(S, 2)))
        rec = perturb_observations(self.rec, self.pairs[idx], off)
        # DLT points from the corrupted normalized measurements with the true [R | t]
        sc = scene_from_reconstruction(rec)
        P = np.concatenate([sc.image_rotations(), sc.image_translations()[:, :, None]], axis=2)
        X = vgg.triangulate_dlt(P, sc.obs_image, sc.obs_point, sc.obs_uv, sc.num_points)
        bad = ~np.all(np.isfinite(X), axis=1)
        X[bad] = sc.points[bad]
        none = np.zeros(sc.num_observations, bool)
        rec = apply_solution(rec, sc, sc.frame_translations, X, none, np.zeros(sc.num_points, bool))
        return rec, self.pairs[idx]


def corridor_base(num_points: int = 740, seed: int = 0) -> Base:
    sc = corridor_scene(num_points=num_points, seed=seed)
    rec, _ = array_scene_reconstruction(sc)
    C = sc.centers()
    return Base("corridor", rec, {i + 1: C[i] for i in range(len(C))})


def house_base(root: Path, max_gt_error_px: float = 2.0) -> Base:
    data = vgg.read_model_house(root / "vgg_model_house")
    X = data.points3D
    xy = np.asarray([data.points2D[v][p] for v, p in zip(data.obs_view, data.obs_point2D)])
    proj, _ = vgg.project(data.P, data.obs_view, data.obs_track, X)
    keep = np.linalg.norm(proj - xy, axis=1) <= max_gt_error_px
    data.obs_view, data.obs_point2D, data.obs_track = data.obs_view[keep], data.obs_point2D[keep], \
        data.obs_track[keep]
    imp = vgg.import_vgg(data, points="truth")
    C = -np.einsum("vba,vb->va", imp.views.R, imp.views.t)
    return Base("model_house", imp.reconstruction, {v + 1: C[v] for v in range(len(C))})


def _accuracy(rec, base: Base) -> float:
    est = image_centers_by_id(rec)
    ids = [i for i in base.true_centers if i in est]
    if len(ids) < 3:
        return float("nan")
    return camera_accuracy(np.array([est[i] for i in ids]), np.array([base.true_centers[i] for i in ids]))


def run_one(base: Base, S: int, a: float, seed: int, methods: list[str], sigma: float,
            decision: str = "estimator") -> dict:
    rng = np.random.default_rng(seed)
    rec, bad_pairs = base.corrupted(S, a, rng)
    bad = keys(bad_pairs)
    out = {}
    for m in methods:
        t0 = time.perf_counter()
        if m in BASELINES:
            if m == "glomap":
                b = baselines.glomap_positioning(rec, seed=seed)
            else:
                b = baselines.colmap_filter(rec, min_tri_angle_deg=1.5 if m == "colmap_filter" else 0.0)
            flagged, new_rec, cycles = keys(b.removed), b.reconstruction, None
        else:
            r = run_estimator(rec, m, sigma, decision=decision)
            if "error" in r:
                out[m] = {"error": r["error"]}
                continue
            flagged, new_rec, cycles = keys(r["outlier_keys"]), r["reconstruction"], r["cycles"]
        tp = int(np.isin(flagged, bad).sum())
        out[m] = {"tp": tp, "fp": int(len(flagged) - tp), "accuracy": _accuracy(new_rec, base),
                  "cycles": cycles, "seconds": time.perf_counter() - t0}
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None)
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--scenes", default="corridor,model_house")
    ap.add_argument("--estimators", default="l1,dk,irlp,sh")
    ap.add_argument("--baselines", default=",".join(BASELINES))
    ap.add_argument("--a", default="5,10", help="outlier offset magnitudes a (px)")
    ap.add_argument("--S", default="20,200,500,1000", help="numbers of injected outliers")
    ap.add_argument("--repetitions", type=int, default=50)
    ap.add_argument("--sigma", type=float, default=1.0)
    ap.add_argument("--corridor-points", type=int, default=740, help="size of the corridor-like scene")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="corridor only, S in {20, 200}, a = 5, 2 repetitions")
    ap.add_argument("--out-name", default="injection", help="output file stem [injection]")
    ap.add_argument("--decision", default="estimator", choices=["estimator", "refit"],
                    help="who decides: the estimator's own rule (the paper's protocol) or the refit stage "
                         "(clean's default) [estimator]")
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.scenes, a.S, a.a, a.repetitions = "corridor", "20,200", "5", 2
    avail, missing = split_estimators([e for e in a.estimators.split(",") if e])
    base_methods = [b for b in a.baselines.split(",") if b]
    if "glomap" in base_methods and not baselines.glomap_available():
        base_methods.remove("glomap")
        missing.append("glomap (pycolmap has no run_global_positioning)")
    methods = avail + base_methods
    bases = []
    for name in a.scenes.split(","):
        bases.append(corridor_base(a.corridor_points, a.seed) if name == "corridor" else house_base(data_root(a.data)))
    S_list, a_list = [int(x) for x in a.S.split(",")], [float(x) for x in a.a.split(",")]
    results, rows = [], []
    t_start = time.perf_counter()
    def _write(partial: bool, quiet: bool) -> dict:
        md = ["## Outlier injection (Dalalyan & Keriven, Table 1 protocol)\n",
              f"sigma = {a.sigma} px; {a.repetitions} repetitions per row (paper: 500); S capped at a quarter of the "
              "measurements. Paper column (corridor rows only, the paper's real corridor): l1 = TP / FP / accuracy of "
              "'our procedure', sh = TP / FP / accuracy / cycles of the SH-procedure.\n",
              markdown_table(["scene", "a", "S", "method", "reps", "TP", "TP std", "FP", "FP std", "accuracy",
                              "acc. std", "cycles", "seconds", "paper"], rows)]
        if missing:
            md.append(f"\nNot run (not available yet): {', '.join(missing)}.")
        md.append("\nBaselines count every observation they remove (COLMAP's filter deletes whole points); "
                  "colmap_filter_no_angle = the same filter without the 1.5 deg triangulation-angle rule (under "
                  "forward motion most of colmap_filter's FP are points below 1.5 deg).")
        out = {"sigma_px": a.sigma, "repetitions": a.repetitions, "scenes": [b.name for b in bases],
               "measurements": {b.name: b.scene.num_observations for b in bases},
               "points": {b.name: b.scene.num_points for b in bases}, "rows": results, "skipped": missing,
               "quick": a.quick, "seconds_total": time.perf_counter() - t_start, "partial": partial}
        write_outputs(a.out, a.out_name, out, "\n".join(md), quiet=quiet)
        return out

    for base in bases:
        N = base.scene.num_observations
        for av in a_list:
            for S in S_list:
                S_eff = min(S, N // 4)
                reps = [run_one(base, S_eff, av, a.seed * 100003 + 1000 * S + int(av) * 7 + k, methods, a.sigma,
                                decision=a.decision)
                        for k in range(a.repetitions)]
                for m in methods:
                    vals = [r[m] for r in reps if m in r and "error" not in r[m]]
                    stat = {k: mean_std([v[k] for v in vals]) for k in ("tp", "fp", "accuracy", "seconds")}
                    cyc = [v["cycles"] for v in vals if v["cycles"] is not None]
                    stat["cycles"] = mean_std(cyc) if cyc else (None, None)
                    errors = [r[m]["error"] for r in reps if m in r and "error" in r[m]]
                    paper = PAPER.get((int(av), S)) if base.name == "corridor" else None
                    pp = None if paper is None else (paper[0] if m == "l1" else paper[1] if m == "sh" else None)
                    results.append({"scene": base.name, "a": av, "S": S, "S_used": S_eff, "measurements": N,
                                    "method": m, "repetitions": len(vals), "errors": errors[:3],
                                    **{f"{k}_mean": v[0] for k, v in stat.items()},
                                    **{f"{k}_std": v[1] for k, v in stat.items()},
                                    "paper": None if pp is None else dict(zip(("tp", "fp", "accuracy", "cycles"), pp))})
                    r = results[-1]
                    rows.append([base.name, int(av), S_eff, m, len(vals), r["tp_mean"], r["tp_std"], r["fp_mean"],
                                 r["fp_std"], r["accuracy_mean"], r["accuracy_std"], r["cycles_mean"],
                                 r["seconds_mean"],
                                 "" if pp is None else " / ".join(f"{x:g}" for x in pp)])
                _write(True, True)  # results so far (a long run can be cut and still report)
    return _write(False, a.quiet)


if __name__ == "__main__":
    main()
