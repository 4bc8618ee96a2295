"""Maximum-consensus quality (001_..., section 6.1): hyperplane fitting over outlier ratios 5%-80%.

N = 250 points around an 8-dimensional hyperplane (y = x.theta + N(0, 0.1^2),
x uniform in [-1, 1]^8), a fraction of them corrupted by uniform noise in
[-10, 10], inlier threshold eps = 0.3. Reported per outlier ratio: mean
consensus size (|x.theta - y| <= eps at each method's estimate) and time of

* ``l1``: Olsson's L1 relaxation, min sum s_i s.t. |x_i.theta - y_i| <= eps + s_i
  (one LP, Clarabel, written here);
* ``ransac``: plain RANSAC (minimal samples of 8, confidence 0.99, at most
  2,000 iterations, written here);
* ``irlp``, ``sh``, ``mip``: from ``colmap_linf.maxcon`` when that module has
  them; the benchmark expects per-method functions ``irlp(X, y, eps)``,
  ``sh(X, y, eps)``, ``mip(X, y, eps)`` returning an object with ``theta`` (or
  ``inliers``), or ``hyperplane_experiment``. Missing ones are skipped and
  named in the output.

Example:
    python scripts/bench_maxcon.py --out results --instances 20
"""

from __future__ import annotations

import argparse
import importlib
import time
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..problem.lp import LinearProgram
from ..solvers import SolverOptions, get_backend
from .common import markdown_table, mean_std, write_outputs

EXTERNAL = ("irlp", "sh", "mip")


def hyperplane_instance(n: int, dim: int, ratio: float, rng: np.random.Generator, sigma_in: float = 0.1):
    X = rng.uniform(-1, 1, size=(n, dim))
    theta = rng.normal(size=dim)
    y = X @ theta + rng.normal(scale=sigma_in, size=n)
    k = int(round(ratio * n))
    bad = rng.choice(n, size=k, replace=False)
    y[bad] += rng.uniform(-10, 10, size=k)
    return X, y


def consensus(X, y, theta, eps) -> int:
    return int(np.sum(np.abs(X @ theta - y) <= eps + 1e-9))


def l1_maxcon(X, y, eps, solver: str = "clarabel"):
    """min sum s  s.t.  -eps - s <= X theta - y <= eps + s, s >= 0."""
    n, d = X.shape
    I = sp.identity(n, format="csr")
    Xs = sp.csr_matrix(X)
    A = sp.vstack([sp.hstack([Xs, -I]), sp.hstack([-Xs, -I])]).tocsr()
    b = np.concatenate([y + eps, -y + eps])
    c = np.concatenate([np.zeros(d), np.ones(n)])
    lb = np.concatenate([np.full(d, -np.inf), np.zeros(n)])
    ub = np.full(d + n, np.inf)
    res = get_backend(solver).solve(LinearProgram(c, A, b, lb, ub), SolverOptions())
    return res.x[:d]


def ransac(X, y, eps, rng, confidence: float = 0.99, max_iterations: int = 2000):
    n, d = X.shape
    best, best_theta, it, need = -1, np.zeros(d), 0, max_iterations
    while it < min(need, max_iterations):
        idx = rng.choice(n, size=d, replace=False)
        try:
            theta = np.linalg.solve(X[idx], y[idx])
        except np.linalg.LinAlgError:
            it += 1
            continue
        c = consensus(X, y, theta, eps)
        if c > best:
            best, best_theta = c, theta
            w = best / n
            need = int(np.ceil(np.log(1 - confidence) / np.log(max(1 - w**d, 1e-12)))) if w < 1 else 1
        it += 1
    # refit on the consensus set (least squares), keep it if it does not lose inliers
    mask = np.abs(X @ best_theta - y) <= eps
    if mask.sum() >= d:
        ref = np.linalg.lstsq(X[mask], y[mask], rcond=None)[0]
        if consensus(X, y, ref, eps) >= best:
            best_theta = ref
    return best_theta


def external_methods() -> tuple[dict, list[str]]:
    """Functions from colmap_linf.maxcon that exist; and the names that do not."""
    try:
        mod = importlib.import_module("colmap_linf.maxcon")
    except ImportError:
        return {}, [f"{m} (colmap_linf.maxcon not importable)" for m in EXTERNAL]
    found = {m: getattr(mod, m) for m in EXTERNAL if callable(getattr(mod, m, None))}
    return found, [f"{m} (not in colmap_linf.maxcon)" for m in EXTERNAL if m not in found]


def _theta_of(out, X, y, eps):
    for attr in ("theta", "x", "params"):
        if hasattr(out, attr):
            return np.asarray(getattr(out, attr), float)[: X.shape[1]]
    if isinstance(out, dict) and "theta" in out:
        return np.asarray(out["theta"], float)
    if isinstance(out, np.ndarray) and out.shape == (X.shape[1],):
        return out
    return None


def _consensus_of(out, X, y, eps) -> int:
    th = _theta_of(out, X, y, eps)
    if th is not None:
        return consensus(X, y, th, eps)
    inl = getattr(out, "inliers", out.get("inliers") if isinstance(out, dict) else None)
    return int(np.sum(np.asarray(inl, bool)))


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", type=Path, default=Path("results"))
    ap.add_argument("--n", type=int, default=250)
    ap.add_argument("--dim", type=int, default=8)
    ap.add_argument("--eps", type=float, default=0.3)
    ap.add_argument("--ratios", default="0.05,0.1,0.2,0.3,0.4,0.5,0.6,0.7,0.8")
    ap.add_argument("--instances", type=int, default=None, help="instances per ratio [100; --quick 5]")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="3 ratios, 5 instances (unless --instances)")
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    if a.quick:
        a.ratios = "0.1,0.4,0.7"
    if a.instances is None:
        a.instances = 5 if a.quick else 100
    ext, missing = external_methods()
    methods = ["l1", "ransac", *ext]
    ratios = [float(r) for r in a.ratios.split(",")]
    results, rows = [], []
    for ratio in ratios:
        cons = {m: [] for m in methods}
        secs = {m: [] for m in methods}
        errors = {}
        for k in range(a.instances):
            rng = np.random.default_rng(a.seed * 7919 + int(ratio * 1000) * 1009 + k)
            X, y = hyperplane_instance(a.n, a.dim, ratio, rng)
            for m in methods:
                t0 = time.perf_counter()
                try:
                    if m == "l1":
                        c = consensus(X, y, l1_maxcon(X, y, a.eps), a.eps)
                    elif m == "ransac":
                        c = consensus(X, y, ransac(X, y, a.eps, rng), a.eps)
                    else:
                        c = _consensus_of(ext[m](X, y, a.eps), X, y, a.eps)
                except Exception as exc:  # an external method under construction: record, go on
                    errors[m] = f"{type(exc).__name__}: {exc}"[:200]
                    continue
                secs[m].append(time.perf_counter() - t0)
                cons[m].append(c)
        row = {"outlier_ratio": ratio, "instances": a.instances, "errors": errors}
        for m in methods:
            row[m] = {"consensus_mean": mean_std(cons[m])[0], "consensus_std": mean_std(cons[m])[1],
                      "seconds_mean": mean_std(secs[m])[0], "runs": len(cons[m])}
            if "mip" in ext and cons["mip"] and len(cons[m]) == len(cons["mip"]):
                row[m]["gap_to_mip_mean"] = float(np.mean(np.array(cons["mip"]) - np.array(cons[m])))
        results.append(row)
        rows.append([f"{ratio:.0%}"] + [v for m in methods for v in (row[m]["consensus_mean"],
                                                                       row[m]["seconds_mean"])])
    header = ["outliers"] + [h for m in methods for h in (f"{m} consensus", f"{m} s")]
    md = [f"## MaxCon, hyperplane fitting (001_... section 6.1): N = {a.n}, d = {a.dim}, eps = {a.eps}, "
          f"{a.instances} instances per ratio\n", markdown_table(header, rows)]
    if missing:
        md.append(f"\nNot run: {', '.join(missing)}.")
    out = {"n": a.n, "dim": a.dim, "eps": a.eps, "instances": a.instances, "methods": methods, "rows": results,
           "skipped": missing, "quick": a.quick}
    write_outputs(a.out, "maxcon", out, "\n".join(md), quiet=a.quiet)
    return out


if __name__ == "__main__":
    main()
