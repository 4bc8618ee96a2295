"""Real COLMAP models with injected gross observations: colmap-linf against COLMAP's filter and GLOMAP.

For every COLMAP model in the shared data folder (``*/sparse/0``), 5% of the
observations are moved by gross offsets (each coordinate sign * (20 + 4 Exp(1))
px, fixed seed); the 3D points stay where the uncorrupted model has them. Then:

* colmap-linf estimators (sigma auto, i.e. robust noise level x sqrt(4 log N));
* COLMAP's filter as users run it: bundle adjustment, then
  ``ObservationManager.filter_all_points3D(4 px, 1.5 deg)`` and short-track removal;
* GLOMAP positioning: ``pycolmap.run_global_positioning`` (defaults, random
  init, input rotations), BA, the same filter, similarity back to the input frame.

Reported per model and method: precision and recall of the injected
observations among those removed, the fraction of genuine observations kept,
the camera-centre change against the uncorrupted model (largest centre
distance, after centring and scaling both to unit mean distance), time.

Example:
    python scripts/bench_real_models.py --out results
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..colmap_io import image_centers_by_id, read_reconstruction, scene_from_reconstruction
from ..datasets.synthetic import perturb_observations
from . import baselines
from .harness import camera_accuracy, data_root, markdown_table, split_estimators, write_outputs
from .runner import keys, run_estimator


def find_models(root: Path) -> list[Path]:
    return sorted(p for p in root.glob("*/sparse/0") if p.is_dir())


def centre_change(rec, ref_centers: dict) -> float:
    est = image_centers_by_id(rec)
    ids = [i for i in ref_centers if i in est]
    if len(ids) < 3:
        return float("nan")
    return camera_accuracy(np.array([est[i] for i in ids]), np.array([ref_centers[i] for i in ids]))


def run_model(path: Path, methods: list[str], ratio: float, seed: int, sigma) -> dict:
    rec0 = read_reconstruction(path)
    scene = scene_from_reconstruction(rec0)
    pairs = np.stack([scene.image_ids[scene.obs_image], scene.obs_point2D_idx], axis=1)
    rng = np.random.default_rng(seed)
    k = int(round(ratio * len(pairs)))
    idx = np.sort(rng.choice(len(pairs), size=k, replace=False))
    off = rng.choice([-1.0, 1.0], size=(k, 2)) * (20.0 + 4.0 * rng.exponential(1.0, size=(k, 2)))
    rec = perturb_observations(rec0, pairs[idx], off)
    bad = keys(pairs[idx])
    n_genuine = len(pairs) - k
    ref = image_centers_by_id(rec0)
    name = path.parent.parent.name if path.name == "0" and path.parent.name == "sparse" else path.parent.name
    out = {"model": name, "images": rec0.num_reg_images(), "points": rec0.num_points3D(),
           "observations": len(pairs), "injected": k, "methods": {}}
    for m in methods:
        t0 = time.perf_counter()
        if m == "colmap_filter":
            b = baselines.colmap_filter(rec)
            flagged, new, extra = keys(b.removed), b.reconstruction, {}
        elif m == "glomap":
            b = baselines.glomap_positioning(rec, seed=seed)
            flagged, new, extra = keys(b.removed), b.reconstruction, b.info
        else:
            r = run_estimator(rec, m, sigma)
            if "error" in r:
                out["methods"][m] = {"error": r["error"]}
                continue
            flagged, new = keys(r["removed_keys"]), r["reconstruction"]
            extra = {"sigma_px": r["result"].sigma_px, "outliers": r["counts"]["removed_outliers"]}
        seconds = time.perf_counter() - t0
        tp = int(np.isin(flagged, bad).sum())
        out["methods"][m] = {"removed": int(len(flagged)), "tp": tp,
                             "precision": tp / len(flagged) if len(flagged) else float("nan"),
                             "recall": tp / k if k else float("nan"),
                             "genuine_kept": (n_genuine - (len(flagged) - tp)) / n_genuine,
                             "centre_change": centre_change(new, ref), "seconds": seconds, **extra}
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None)
    ap.add_argument("--models", default=None, help="comma-separated model folders [every */sparse/0 in --data]")
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--estimators", default="l1,dk,irlp,sh")
    ap.add_argument("--baselines", default="colmap_filter,glomap")
    ap.add_argument("--ratio", type=float, default=0.05)
    ap.add_argument("--sigma", default="auto")
    ap.add_argument("--max-observations", type=int, default=None, help="skip models with more observations")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="only models with at most 20,000 observations")
    ap.add_argument("--out-name", default="real_models", help="output file stem [real_models]")
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    paths = [Path(p) for p in a.models.split(",")] if a.models else find_models(data_root(a.data))
    limit = a.max_observations or (20000 if a.quick else None)
    avail, missing = split_estimators([e for e in a.estimators.split(",") if e])
    base = [b for b in a.baselines.split(",") if b]
    if "glomap" in base and not baselines.glomap_available():
        base.remove("glomap")
        missing.append("glomap (pycolmap has no run_global_positioning)")
    sigma = a.sigma if a.sigma == "auto" else float(a.sigma)
    results, rows, skipped_models = [], [], []
    def _write(partial: bool, quiet: bool) -> dict:
        md = [f"## Real models, {a.ratio:.0%} injected gross observations (>= 20 px per coordinate)\n",
              markdown_table(["model", "observations", "injected", "method", "removed", "precision", "recall",
                              "genuine kept", "centre change", "seconds"], rows)]
        if missing:
            md.append(f"\nNot run (not available yet): {', '.join(missing)}.")
        if skipped_models:
            md.append(f"\nModels skipped: {'; '.join(skipped_models)}.")
        md.append("\nRemoved = every observation the method deletes (outliers and the observations of points it "
                  "drops); "
                  "centre change = largest camera-centre distance to the uncorrupted model after centring and scaling "
                  "both to unit mean distance.")
        out = {"ratio": a.ratio, "sigma": sigma, "seed": a.seed, "models": results, "skipped": missing,
               "skipped_models": skipped_models, "quick": a.quick,
               "partial": partial}
        write_outputs(a.out, a.out_name, out, "\n".join(md), quiet=quiet)
        return out

    for p in paths:
        if limit:
            n = read_reconstruction(p).compute_num_observations()
            if n > limit:
                skipped_models.append(f"{p} ({n} observations > {limit})")
                continue
        r = run_model(p, avail + base, a.ratio, a.seed, sigma)
        results.append(r)
        for m, v in r["methods"].items():
            if "error" in v:
                rows.append([r["model"], r["observations"], r["injected"], m, "error: " + v["error"][:50],
                             None, None, None, None, None])
                continue
            rows.append([r["model"], r["observations"], r["injected"], m, v["removed"], v["precision"], v["recall"],
                         v["genuine_kept"], v["centre_change"], v["seconds"]])
        _write(True, True)  # results so far (a long run can be cut and still report)
    return _write(False, a.quiet)


if __name__ == "__main__":
    main()
