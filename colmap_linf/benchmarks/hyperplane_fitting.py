"""Maximum-consensus quality (Purkait, Zach & Eriksson, section 6.1): hyperplane fitting, outlier ratios 5%-80%.

The paper: Purkait, Zach & Eriksson, "Maximum consensus parameter estimation by reweighted L1 methods".

Instances from :func:`colmap_linf.maxcon.hyperplane_problem`: N points around a
hyperplane with d parameters (y = [u, 1].x + N(0, 0.1^2), u uniform in
[-1, 1]^(d-1)), a fraction of the y corrupted by uniform noise in [-10, 10],
inlier threshold eps = 0.3 (paper: N = 250, d = 8). Per outlier ratio and
method: mean consensus size (|residual| <= eps at the method's estimate), time,
and the gap to the exact maximum consensus of
:func:`colmap_linf.maxcon.exact_maxcon` (HiGHS MIP, big-M, per-instance time
limit). A time-limited MIP gives an incumbent (a lower bound on the optimum)
and a proven upper bound; the table reports both, the number of instances
proved optimal, and each method's gap to the incumbent ("gap") and to the
proven bound ("gap <= bound").

Methods: every registered estimator named in ``--estimators`` through
:func:`colmap_linf.maxcon.estimate` (default l1, irlp, sh) and plain RANSAC
(minimal samples of d, confidence 0.99, at most 2,000 iterations, least-squares
refit on the consensus set; written here).

Example:
    python scripts/bench_maxcon.py --out results --instances 10 --mip-time-limit 60
    python scripts/bench_maxcon.py --out results --n 100 --dim 4 --out-name maxcon_small
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from .. import maxcon
from .harness import markdown_table, mean_std, split_estimators, write_outputs


def ransac(problem: maxcon.MaxConProblem, rng, confidence: float = 0.99, max_iterations: int = 2000) -> np.ndarray:
    """Plain RANSAC for linear residuals |a.x + b|: minimal samples of d, adaptive iteration count."""
    a, b = problem.a, problem.b
    n, d = a.shape
    best, best_x, it, need = -1, np.zeros(d), 0, max_iterations
    while it < min(need, max_iterations):
        it += 1
        idx = rng.choice(n, size=d, replace=False)
        try:
            x = np.linalg.solve(a[idx], -b[idx])
        except np.linalg.LinAlgError:
            continue
        c = int(problem.consensus(x).sum())
        if c > best:
            best, best_x = c, x
            w = best / n
            need = int(np.ceil(np.log(1 - confidence) / np.log(max(1 - w**d, 1e-12)))) if w < 1 else 1
    mask = problem.consensus(best_x)
    if mask.sum() >= d:  # refit on the consensus set; keep it if it does not lose inliers
        ref = np.linalg.lstsq(a[mask], -b[mask], rcond=None)[0]
        if problem.consensus(ref).sum() >= best:
            best_x = ref
    return best_x


def main(argv=None) -> dict:
    import time

    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--out-name", default="maxcon", help="output file stem [maxcon]")
    ap.add_argument("--n", type=int, default=250)
    ap.add_argument("--dim", type=int, default=None, help="parameters d [8; --quick 4]")
    ap.add_argument("--eps", type=float, default=0.3)
    ap.add_argument("--ratios", default="0.05,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8")
    ap.add_argument("--instances", type=int, default=None, help="instances per ratio [10; --quick 5]")
    ap.add_argument("--estimators", default="l1,irlp,sh", help="registered estimators to run [l1,irlp,sh]")
    ap.add_argument("--mip-time-limit", type=float, default=None, help="seconds per MIP [60; --quick 10]")
    ap.add_argument("--mip-box", type=float, default=100.0, help="MIP parameter box |x_j| <= box [100]")
    ap.add_argument("--no-mip", action="store_true", help="skip the exact MIP")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="3 ratios, 5 instances, d = 4 (unless given)")
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.ratios = "0.1,0.4,0.7"
    if a.instances is None:
        a.instances = 5 if a.quick else 10
    if a.dim is None:
        a.dim = 4 if a.quick else 8
    if a.mip_time_limit is None:
        a.mip_time_limit = 10.0 if a.quick else 60.0
    estimators, missing = split_estimators([m for m in a.estimators.split(",") if m])
    methods = [*estimators, "ransac"] + ([] if a.no_mip else ["mip"])
    ratios = [float(r) for r in a.ratios.split(",")]
    results, rows = [], []
    for ratio in ratios:
        cons = {m: [] for m in methods}
        secs = {m: [] for m in methods}
        mip_bound, mip_opt, errors = [], [], {}
        for k in range(a.instances):
            seed = a.seed * 7919 + int(round(ratio * 1000)) * 1009 + k
            prob, _, _ = maxcon.hyperplane_problem(a.n, a.dim, ratio, eps=a.eps, seed=seed)
            for m in methods:
                t0 = time.perf_counter()
                try:
                    if m == "ransac":
                        c = int(prob.consensus(ransac(prob, np.random.default_rng(seed))).sum())
                    elif m == "mip":
                        res = maxcon.exact_maxcon(prob, box=a.mip_box, time_limit=a.mip_time_limit)
                        c = res.consensus
                        mip_opt.append(bool(res.info["optimal"]))
                        # the proven upper bound (integral objective: floor with a tolerance)
                        mip_bound.append(float(np.floor(res.info["mip_bound"] + 1e-6)))
                    else:
                        c = maxcon.estimate(prob, m).consensus
                except Exception as exc:  # record and go on: a failure is a result too
                    errors[m] = f"{type(exc).__name__}: {exc}"[:200]
                    continue
                secs[m].append(time.perf_counter() - t0)
                cons[m].append(c)
        row = {"outlier_ratio": ratio, "instances": a.instances, "errors": errors}
        full = "mip" in methods and len(cons["mip"]) == a.instances
        for m in methods:
            row[m] = {"consensus_mean": mean_std(cons[m])[0], "consensus_std": mean_std(cons[m])[1],
                      "seconds_mean": mean_std(secs[m])[0], "runs": len(cons[m])}
            if full and len(cons[m]) == a.instances:
                row[m]["gap_to_mip_mean"] = float(np.mean(np.array(cons["mip"]) - np.array(cons[m])))
                row[m]["gap_to_bound_mean"] = float(np.mean(np.array(mip_bound) - np.array(cons[m])))
        if "mip" in methods:
            row["mip"].update({"optimal_runs": int(sum(mip_opt)), "bound_mean": mean_std(mip_bound)[0]})
        results.append(row)
        line = [f"{ratio:.0%}"]
        if "mip" in methods:
            line += [row["mip"]["consensus_mean"], row["mip"]["bound_mean"],
                     f"{row['mip']['optimal_runs']}/{a.instances}", row["mip"]["seconds_mean"]]
        for m in methods:
            if m == "mip":
                continue
            line += [row[m]["consensus_mean"]]
            if "mip" in methods:
                line += [row[m].get("gap_to_mip_mean"), row[m].get("gap_to_bound_mean")]
            line += [row[m]["seconds_mean"]]
        rows.append(line)
    header = ["outliers"]
    if "mip" in methods:
        header += ["MIP consensus", "MIP bound", "MIP optimal", "MIP s"]
    for m in methods:
        if m == "mip":
            continue
        header += [f"{m} consensus"] + ([f"{m} gap", f"{m} gap <= bound"] if "mip" in methods else []) + [f"{m} s"]
    md = [f"## MaxCon, hyperplane fitting (Purkait, Zach & Eriksson, section 6.1): N = {a.n}, d = {a.dim}, "
          f"eps = {a.eps}, "
          f"{a.instances} instances per ratio"
          + ("" if a.no_mip else f", MIP time limit {a.mip_time_limit:g} s, box |x_j| <= {a.mip_box:g}") + "\n",
          markdown_table(header, rows)]
    if "mip" in methods:
        md.append("\ngap = MIP incumbent - consensus; gap <= bound = proven MIP upper bound - consensus "
                  "(equal when every MIP is optimal); means over instances.")
    errs = {r["outlier_ratio"]: r["errors"] for r in results if r["errors"]}
    if errs:
        md.append(f"\nErrors: {errs}")
    if missing:
        md.append(f"\nNot run (not registered): {', '.join(missing)}.")
    out = {"n": a.n, "dim": a.dim, "eps": a.eps, "instances": a.instances, "methods": methods,
           "mip_time_limit": None if a.no_mip else a.mip_time_limit, "mip_box": a.mip_box,
           "rows": results, "skipped": missing,
           "quick": a.quick}
    write_outputs(a.out, a.out_name, out, "\n".join(md), quiet=a.quiet)
    return out


if __name__ == "__main__":
    main()
