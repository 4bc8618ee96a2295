"""Detection benchmark: do the defaults find the errors that real models hold?

For every COLMAP model in the shared data folder, a share of the
observations (5%) is moved by sign * (a + Exp(1)) px per coordinate
(Dalalyan & Keriven's protocol, section 7.2), for several a. Two protocols:

* ``P1``: the errors go into the finished model (the papers' protocol); the
  geometry is the uncorrupted one.
* ``P2``: the errors go in, then one default pycolmap bundle adjustment runs
  before cleaning, so that the geometry has absorbed them as in a mapper's
  output.

``a = 0`` is the uncorrupted model (P2: after one more BA), where the ideal is
to remove nothing and move nothing.

Methods: ``clean`` with its defaults, chosen estimator / decision-stage pairs
(``l1/estimator`` is the estimator's own rule, ``l1/refit`` the refit stage),
COLMAP's filter (BA, then 4 px and 1.5 deg, short tracks) and GLOMAP
positioning (+ BA + the same filter). Bounds beside them:

* ``oracle``: an observation is flagged when its error under the uncorrupted
  geometry exceeds the mapper's 4 px;
* ``2-view bound``: the recall no method can pass, because an error along the
  epipolar line of a 2-view track cannot be seen: injected observations on
  2-view tracks whose distance to the epipolar line of the other observation
  (uncorrupted cameras) is at most 4 px count as undetectable.

Measures: recall, genuine kept, precision, the camera-centre shift against
the uncorrupted model (similarity-aligned; median and max, in scene radii:
the RMS distance of the uncorrupted centres to their centroid), the fit of the
kept observations (median and p95 pixel error in the output, against the same
observations in the input), and seconds.

Example:
    python scripts/bench_detection.py --out results/detection
    colmap-linf bench detection --quick
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ..colmap_io import image_centers_by_id, pixel_errors, read_reconstruction, scene_from_reconstruction
from ..colmap_io.bundle_adjustment import similarity
from ..datasets.synthetic import perturb_observations
from ..errors import ColmapLinfError
from ..pipeline.clean import clean
from ..pipeline.options import CleanOptions
from . import baselines
from .harness import data_root, markdown_table, write_outputs

DEFAULT_METHODS = ("clean", "l1/estimator", "irlp/refit", "colmap_filter", "glomap")
MAPPER_BOUND_PX = 4.0


def find_models(root: Path) -> list[Path]:
    return sorted(p for p in root.glob("*/sparse/0") if p.is_dir())


def obs_keys(scene) -> np.ndarray:
    """(N,) int64 key image_id * 2^32 + point2D_idx of every observation of ``scene``."""
    return scene.image_ids[scene.obs_image].astype(np.int64) * (1 << 32) + scene.obs_point2D_idx.astype(np.int64)


def pair_keys(pairs: np.ndarray) -> np.ndarray:
    """(K,) keys of (K, >= 2) rows whose first two columns are image_id, point2D_idx."""
    pairs = np.asarray(pairs, np.int64)
    pairs = pairs.reshape(-1, 2) if pairs.ndim == 1 else pairs[:, :2]
    return pairs[:, 0] * (1 << 32) + pairs[:, 1]


def inject(rec0, scene0, a: float, ratio: float, seed: int):
    """A corrupted copy of ``rec0``, the (N,) mask of moved observations and their (N, 2) offsets (px)."""
    n = scene0.num_observations
    bad = np.zeros(n, bool)
    off = np.zeros((n, 2))
    if a <= 0:
        return perturb_observations(rec0, np.zeros((0, 2), np.int64), np.zeros((0, 2))), bad, off
    rng = np.random.default_rng(seed)
    k = int(round(ratio * n))
    idx = np.sort(rng.choice(n, size=k, replace=False))
    off[idx] = rng.choice([-1.0, 1.0], size=(k, 2)) * (a + rng.exponential(1.0, size=(k, 2)))
    bad[idx] = True
    pairs = np.stack([scene0.image_ids[scene0.obs_image], scene0.obs_point2D_idx], axis=1)
    return perturb_observations(rec0, pairs[idx], off[idx]), bad, off


def oracle_errors(rec0, scene0, offsets: np.ndarray) -> np.ndarray:
    """(N,) pixel error of every (moved) observation under the uncorrupted geometry."""
    from ..colmap_io import pixel_residual_vectors

    return np.linalg.norm(pixel_residual_vectors(rec0, scene0) + offsets, axis=1)


def two_view_undetectable(scene0, bad: np.ndarray, offsets: np.ndarray, tau_px: float) -> np.ndarray:
    """(N,) moved observations on 2-view tracks within ``tau_px`` of the other view's epipolar line."""
    track = np.bincount(scene0.obs_point, minlength=scene0.num_points)
    two = np.nonzero(track[scene0.obs_point] == 2)[0]
    out = np.zeros(scene0.num_observations, bool)
    if len(two) == 0:
        return out
    order = two[np.argsort(scene0.obs_point[two], kind="stable")]
    o1, o2 = order[0::2], order[1::2]
    R = scene0.image_rotations()
    t = scene0.image_translations()
    s = scene0.obs_norm_per_px
    uv = scene0.obs_uv + offsets * s[:, None]  # the moved measurement, normalized (local pixel scale)

    def dist(i, j):  # distance of observation i to the epipolar line of observation j, pixels of i's image
        Ri, ti = R[scene0.obs_image[i]], t[scene0.obs_image[i]]
        Rj, tj = R[scene0.obs_image[j]], t[scene0.obs_image[j]]
        Rij = np.einsum("nab,ncb->nac", Ri, Rj)  # i_from_j
        tij = ti - np.einsum("nab,nb->na", Rij, tj)
        xj = np.concatenate([uv[j], np.ones((len(j), 1))], axis=1)
        xi = np.concatenate([uv[i], np.ones((len(i), 1))], axis=1)
        line = np.cross(tij, np.einsum("nab,nb->na", Rij, xj))  # E x_j with E = [t]x R
        num = np.abs(np.einsum("na,na->n", xi, line))
        return num / np.maximum(np.linalg.norm(line[:, :2], axis=1), 1e-300) / s[i]

    d1, d2 = dist(o1, o2), dist(o2, o1)
    out[o1] = bad[o1] & (d1 <= tau_px)
    out[o2] = bad[o2] & (d2 <= tau_px)
    return out


def scene_radius(centres: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((centres - centres.mean(axis=0)) ** 2, axis=1)))) or 1.0


def camera_shift(rec, ref_centres: dict, radius: float) -> tuple[float, float]:
    """(median, max) distance of the camera centres to ``ref_centres`` after a similarity, in radii."""
    now = image_centers_by_id(rec)
    ids = sorted(set(now) & set(ref_centres))
    if len(ids) < 3:
        return float("nan"), float("nan")
    src = np.array([now[i] for i in ids])
    dst = np.array([ref_centres[i] for i in ids])
    s, R, t = similarity(src, dst)
    d = np.linalg.norm((s * src @ R.T + t) - dst, axis=1) / radius
    return float(np.median(d)), float(d.max())


def kept_fit(rec_in, scene_in, err_in: np.ndarray, rec_out) -> dict:
    """Median and p95 pixel error of the kept observations, in the input and in the output."""
    try:
        scene_out = scene_from_reconstruction(rec_out)
    except ColmapLinfError:  # nothing left
        return {"median_in": float("nan"), "p95_in": float("nan"), "median_out": float("nan"),
                "p95_out": float("nan"), "empty": True}
    err_out = pixel_errors(rec_out, scene_out)
    k_in, k_out = obs_keys(scene_in), obs_keys(scene_out)
    e_in = err_in[np.isin(k_in, k_out)]
    f = np.isfinite(e_in)
    g = np.isfinite(err_out)
    return {"median_in": float(np.median(e_in[f])) if f.any() else float("nan"),
            "p95_in": float(np.percentile(e_in[f], 95)) if f.any() else float("nan"),
            "median_out": float(np.median(err_out[g])) if g.any() else float("nan"),
            "p95_out": float(np.percentile(err_out[g], 95)) if g.any() else float("nan")}


def run_method(rec, method: str, seed: int):
    """(reconstruction, removed (K, 2) image_id / point2D_idx, info) of one method on ``rec``."""
    if method == "colmap_filter":
        b = baselines.colmap_filter(rec)
        return b.reconstruction, b.removed, dict(b.info)
    if method == "glomap":
        b = baselines.glomap_positioning(rec, seed=seed)
        return b.reconstruction, b.removed, dict(b.info)
    if method == "clean":
        opts = CleanOptions()
    else:
        estimator, _, stage = method.partition("/")
        opts = CleanOptions(estimator=estimator, decision=stage or "refit")
    res = clean(rec, opts)
    info = {"threshold_px": res.decision.get("threshold", {}).get("threshold_px_max"),
            "sigma_px": res.sigma_px, "cameras": res.decision.get("cameras"),
            "removed_by_stage1": res.counts.get("removed_by_stage1"),
            "removed_by_stage2_only": res.counts.get("removed_by_stage2_only"),
            "stage2_seconds": res.timings.get("decision"), "solve_seconds": res.timings.get("solve")}
    return res.reconstruction, res.removed[:, :2], info


def run_case(path: Path, a: float, protocol: str, seed: int, methods, ratio: float) -> dict:
    rec0 = read_reconstruction(path)
    scene0 = scene_from_reconstruction(rec0)
    rec, bad, off = inject(rec0, scene0, a, ratio, seed)
    if protocol == "P2":
        baselines.default_bundle_adjustment(rec)
    scene = scene_from_reconstruction(rec)
    keys0 = obs_keys(scene0)
    if not np.array_equal(obs_keys(scene), keys0):  # BA dropped observations behind a camera
        present = np.isin(keys0, obs_keys(scene))
    else:
        present = np.ones(len(keys0), bool)
    err_in_full = pixel_errors(rec, scene)
    ref = image_centers_by_id(rec0)
    radius = scene_radius(np.array(list(ref.values())))
    k = int(bad.sum())
    n_gen = int((~bad).sum())
    bounds = {}
    if k:
        e_or = oracle_errors(rec0, scene0, off)
        flag = e_or > MAPPER_BOUND_PX
        bounds["oracle"] = {"recall": float(np.sum(flag & bad) / k),
                            "genuine_kept": float(np.sum(~flag & ~bad) / n_gen)}
        und = two_view_undetectable(scene0, bad, off, MAPPER_BOUND_PX)
        bounds["two_view_bound_recall"] = float(1.0 - und.sum() / k)
    row = {"model": path.parent.parent.name, "a": a, "protocol": protocol, "seed": seed,
           "observations": int(scene0.num_observations), "injected": k, "bounds": bounds, "methods": {}}
    for m in methods:
        t0 = time.perf_counter()
        try:
            out, removed, info = run_method(rec, m, seed)
        except (ColmapLinfError, RuntimeError, ValueError) as exc:
            row["methods"][m] = {"error": str(exc).splitlines()[0][:200]}
            continue
        seconds = time.perf_counter() - t0
        flagged = np.isin(keys0, pair_keys(removed)) | ~present
        tp = int(np.sum(flagged & bad))
        med, mx = camera_shift(out, ref, radius)
        row["methods"][m] = {
            "removed": int(flagged.sum()), "removed_fraction": float(flagged.mean()),
            "recall": tp / k if k else None,
            "genuine_kept": float(np.sum(~flagged & ~bad) / n_gen),
            "precision": tp / int(flagged.sum()) if flagged.any() and k else None,
            "shift_median": med, "shift_max": mx, "fit": kept_fit(rec, scene, err_in_full, out),
            "seconds": seconds, **info}
    return row


def _table(rows: list[dict]) -> str:
    head = ["model", "P", "a", "method", "recall", "kept", "precision", "shift med", "shift max",
            "fit med in/out", "fit p95 in/out", "s"]
    out = []
    for r in rows:
        b = r["bounds"]
        if b:
            out.append([r["model"], r["protocol"], r["a"], "oracle (bound)", b["oracle"]["recall"],
                        b["oracle"]["genuine_kept"], None, None, None, None, None, None])
            out.append([r["model"], r["protocol"], r["a"], "2-view bound", b["two_view_bound_recall"],
                        None, None, None, None, None, None, None])
        for m, v in r["methods"].items():
            if "error" in v:
                out.append([r["model"], r["protocol"], r["a"], m, "error: " + v["error"][:60]] + [None] * 7)
                continue
            f = v["fit"]
            out.append([r["model"], r["protocol"], r["a"], m, v["recall"], v["genuine_kept"], v["precision"],
                        v["shift_median"], v["shift_max"], f"{f['median_in']:.2f} / {f['median_out']:.2f}",
                        f"{f['p95_in']:.2f} / {f['p95_out']:.2f}", v["seconds"]])
    return markdown_table(head, out)


def summarize(rows: list[dict]) -> dict:
    """Means over seeds: (model, protocol, a, method) -> {recall, kept, shift_max, ...}."""
    acc: dict = {}
    for r in rows:
        for m, v in list(r["methods"].items()) + [("oracle", r["bounds"].get("oracle"))]:
            if not v or "error" in v:
                continue
            key = (r["model"], r["protocol"], r["a"], m)
            acc.setdefault(key, []).append(v)
    out = {}
    for key, vs in acc.items():
        agg = {}
        for f in ("recall", "genuine_kept", "shift_max", "shift_median", "removed_fraction", "seconds"):
            vals = [v.get(f) for v in vs if v.get(f) is not None]
            agg[f] = float(np.mean(vals)) if vals else None
        out["|".join(map(str, key))] = agg
    return out


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default=None)
    ap.add_argument("--models", default=None, help="comma-separated model folders [every */sparse/0 in --data]")
    ap.add_argument("--out", type=Path, default=Path("results/detection"))
    ap.add_argument("--out-name", default="detection")
    ap.add_argument("--a", default="0,3,5,10,20", help="offsets a in px (0 = the uncorrupted model)")
    ap.add_argument("--protocols", default="P1,P2")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--first-seed", type=int, default=0, help="seeds first-seed ... first-seed + seeds - 1")
    ap.add_argument("--ratio", type=float, default=0.05)
    ap.add_argument("--methods", default=",".join(DEFAULT_METHODS))
    ap.add_argument("--quick", action="store_true", help="one seed, a in {0, 5}, the two smallest models")
    ap.add_argument("-q", "--quiet", action="store_true")
    a = ap.parse_args(argv)
    paths = [Path(p) for p in a.models.split(",")] if a.models else find_models(data_root(a.data))
    offsets = [float(x) for x in a.a.split(",") if x]
    seeds = 1 if a.quick else a.seeds
    if a.quick:
        offsets = [0.0, 5.0]
        paths = sorted(paths, key=lambda p: read_reconstruction(p).compute_num_observations())[:2]
    methods = [m for m in a.methods.split(",") if m]
    rows: list[dict] = []

    def write(partial: bool, quiet: bool) -> dict:
        md = [f"## Detection: {a.ratio:.0%} of the observations moved by sign (a + Exp(1)) px per coordinate\n",
              _table(rows),
              "\nP1: errors in the finished model; P2: errors, then one default bundle adjustment. a = 0: the "
              "uncorrupted model. Shift: camera-centre distance to the uncorrupted model after a similarity, in "
              "scene radii (RMS distance of the centres to their centroid). Fit: median / p95 pixel error of "
              "the kept observations, input / output."]
        data = {"ratio": a.ratio, "seeds": seeds, "offsets": offsets, "protocols": a.protocols.split(","),
                "methods": methods, "rows": rows, "summary": summarize(rows), "partial": partial}
        write_outputs(a.out, a.out_name, data, "\n".join(md), quiet=quiet)
        return data

    for p in paths:
        for protocol in a.protocols.split(","):
            for off in offsets:
                for seed in range(a.first_seed, a.first_seed + seeds):
                    if off == 0 and seed != a.first_seed:
                        continue  # the uncorrupted model has no randomness
                    rows.append(run_case(p, off, protocol, seed, methods, a.ratio))
                    write(True, True)
    return write(False, a.quiet)


if __name__ == "__main__":
    main()


# ---------------------------------------------------------------------------------------------- targets
def _get(row, method, field):
    v = row["methods"].get(method)
    return None if not v or "error" in v else v.get(field)


def _mean(rows: list[dict], method: str, field: str):
    vals = [_get(r, method, field) for r in rows]
    vals = [v for v in vals if v is not None]
    return float(np.mean(vals)) if vals else None


def target_table(rows: list[dict], glomap_rows: list[dict] = ()) -> str:
    """The issue's targets per (model, protocol, a), means over the seeds, with the defaults (``clean``).

    ``glomap_rows``: rows of a run with the ``glomap`` method (same inputs: the injection is seeded).
    """
    groups: dict = {}
    for r in rows:
        groups.setdefault((r["model"], r["protocol"], r["a"]), []).append(r)
    gl: dict = {}
    for r in glomap_rows:
        gl.setdefault((r["model"], r["protocol"], r["a"]), []).append(r)
    out = []
    for key, rs in groups.items():
        model, protocol, a = key
        ok_rows = [r for r in rs if _get(r, "clean", "genuine_kept") is not None]
        failed = len(rs) - len(ok_rows)
        seeds = f"{len(ok_rows)}" + (f" (+{failed} refused)" if failed else "")
        if not ok_rows:
            err = rs[0]["methods"].get("clean", {}).get("error", "")
            out.append([model, protocol, a, seeds, "error: " + err[:60]] + [None] * 9)
            continue
        rc, kc = _mean(ok_rows, "clean", "recall"), _mean(ok_rows, "clean", "genuine_kept")
        rf, kf = _mean(ok_rows, "colmap_filter", "recall"), _mean(ok_rows, "colmap_filter", "genuine_kept")
        rg, kg = _mean(gl.get(key, []), "glomap", "recall"), _mean(gl.get(key, []), "glomap", "genuine_kept")
        sc, sf = _mean(ok_rows, "clean", "shift_max"), _mean(ok_rows, "colmap_filter", "shift_max")
        fits = [r["methods"]["clean"]["fit"] for r in ok_rows]
        fit_ok = all(f["median_out"] <= f["median_in"] + 1e-3 and f["p95_out"] <= f["p95_in"] + 1e-3 for f in fits)
        if a == 0:
            verdict = "yes" if (1 - kc) <= 0.005 and (sc or 0) <= 0.01 else "no"
            out.append([model, protocol, 0, seeds, f"removed {1 - kc:.2%}", None, None, None, None,
                        f"{sc:.1e}", f"{sf:.1e}" if sf is not None else None, "yes" if fit_ok else "no", verdict,
                        "" if verdict == "yes" else f"removed {1 - kc:.2%} vs 0.50%" if (1 - kc) > 0.005 else
                        f"shift {sc:.1e} vs 1e-2"])
            continue
        cands = [(x, y) for x, y in ((rf, kf), (rg, kg)) if x is not None]
        best = max(cands, key=lambda c: c[0] + c[1]) if cands else (None, None)
        oracle = float(np.mean([r["bounds"]["oracle"]["recall"] for r in ok_rows]))
        two_view = float(np.mean([r["bounds"].get("two_view_bound_recall", np.nan) for r in ok_rows]))
        ok, short = [], []
        if a >= 5 and best[0] is not None:
            ok.append(rc >= best[0] and kc >= best[1])
            short += [f"recall {rc - best[0]:+.4f}"] * (rc < best[0]) + [f"kept {kc - best[1]:+.4f}"] * (kc < best[1])
        if a == 5 and oracle >= 0.95:
            ok.append(rc >= 0.95 and kc >= 0.99)
            short += [f"recall {rc - 0.95:+.3f} vs 0.95"] * (rc < 0.95)
            short += [f"kept {kc - 0.99:+.3f} vs 0.99"] * (kc < 0.99)
        if sf is not None:  # 1% relative: the same cameras give the same shift up to the BA's last digits
            ok.append(sc <= 1.01 * sf + 1e-12)
            short += [f"shift x{sc / sf:.2f}"] * (not ok[-1])
        ok.append(fit_ok)
        short += ["fit"] * (not fit_ok)
        out.append([model, protocol, a, seeds, f"{rc:.3f} / {kc:.3f}",
                    f"{rf:.3f} / {kf:.3f}" if rf is not None else None,
                    f"{rg:.3f} / {kg:.3f}" if rg is not None else None, f"{oracle:.3f}", f"{two_view:.3f}",
                    f"{sc:.1e}", f"{sf:.1e}" if sf is not None else None, "yes" if fit_ok else "no",
                    ("yes" if all(ok) else "no") if a >= 5 else "-", ", ".join(short) if a >= 5 else ""])
    return markdown_table(["model", "P", "a", "seeds", "clean recall / kept", "COLMAP filter", "GLOMAP",
                           "oracle recall", "2-view bound", "clean shift max", "filter shift max", "fit no worse",
                           "targets met", "missed by"], out)


def write_target_table(paths: list[str], glomap_paths: list[str], out: Path) -> str:
    import json

    def load(ps):  # a later file's row replaces an earlier one of the same case (model, protocol, a, seed)
        rows = {}
        for p in ps:
            for r in json.loads(Path(p).read_text())["rows"]:
                rows[(r["model"], r["protocol"], r["a"], r["seed"])] = r
        return list(rows.values())

    rows, grows = load(paths), load(glomap_paths)
    md = target_table(rows, grows)
    out.write_text("## Detection targets, the defaults of `clean` (means over the seeds)\n\n" + md + "\n")
    return md
