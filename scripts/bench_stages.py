#!/usr/bin/env python
"""Time the stages of ``clean`` other than the solve, and fingerprint what each one produces.

The script behind ``results/speed/2026-12-18-nonsolver.md``. ``record`` runs the
default pipeline's stages on MODEL once, solving stage 1 and keeping it (a
pickle in ``--work``) with a SHA-256 fingerprint of every stage's output;
``check`` (on other code: another worktree on ``PYTHONPATH``) times the same
stages on the recorded stage-1 input without solving again and compares the
fingerprints, so that a change to read, unpack, build, decision, apply or
write is shown to leave every output bit-identical.

Stages (the best of ``--reps`` calls each, ``time.perf_counter``): read
(``colmap_io.read_reconstruction``), unpack (``pipeline.clean.unpack``), build
(the residual model of the first solvable component, ``component._gauge``),
decision (``clean._decide``), apply (``removal.decide_removal`` and
``removal.write_back``) and write (``colmap_io.write_reconstruction``, once).

Example::

    python scripts/bench_stages.py record MODEL --work /tmp/stages --tag 45k
    PYTHONPATH=/path/to/other/worktree python scripts/bench_stages.py check MODEL --work /tmp/stages --tag 45k
"""

from __future__ import annotations

import argparse
import hashlib
import os
import pickle
import sys
import time
from pathlib import Path

import numpy as np


def best(f, n: int):
    """(the shortest of ``n`` calls of ``f`` in seconds, the last call's result)."""
    ts, out = [], None
    for _ in range(n):
        t = time.perf_counter()
        out = f()
        ts.append(time.perf_counter() - t)
    return min(ts), out


def digest(*arrays) -> str:
    """SHA-256 (16 hex digits) of the arrays' dtypes, shapes and bytes."""
    m = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(a)
        m.update(str(a.dtype).encode())
        m.update(str(a.shape).encode())
        m.update(a.tobytes())
    return m.hexdigest()[:16]


def run(mode: str, model_path: str, work: Path, tag: str, reps: int) -> int:
    from colmap_linf.colmap_io import read_reconstruction, write_reconstruction
    from colmap_linf.pipeline import clean as C
    from colmap_linf.pipeline.component import _gauge, solve_components, split_components
    from colmap_linf.pipeline.options import CleanOptions, estimator_options
    from colmap_linf.pipeline.removal import decide_removal, write_back
    from colmap_linf.pipeline.threshold import threshold_in_force

    opts = CleanOptions()
    est = estimator_options(opts)
    t_read, rec = best(lambda: read_reconstruction(model_path), reps)
    t_unpack, model = best(lambda: C.unpack(rec, opts), reps)
    s = model.scene
    out = {"unpack": digest(s.frame_ids, s.frame_rotations, s.frame_translations, s.image_ids, s.image_frame,
                            s.image_camera_ids, s.sensor_rotations, s.sensor_translations, s.point_ids, s.points,
                            s.obs_image, s.obs_point, s.obs_point2D_idx, s.obs_xy, s.obs_uv, s.obs_norm_per_px,
                            model.errors_before, model.far)}
    thr = threshold_in_force(s, opts)
    parts = split_components(s, model.in_lp, opts)
    out["threshold"] = digest(thr.tau_px, thr.sigma_obs)
    sub = [p for k, p in enumerate(parts.parts) if parts.solvable(k)][0].scene
    t_build, gauged = best(lambda: _gauge(sub, est, False), reps)
    M = gauged[0]
    out["build"] = digest(M.A.data, M.A.indices, M.A.indptr, M.b, M.C.data, M.C.indices, M.C.indptr, M.d)
    stage1_file = work / f"stage1_{tag}.pkl"
    if mode == "record":
        stage1 = solve_components(rec, s, parts, thr.sigma_obs, opts, est, None)
        stage1_file.write_bytes(pickle.dumps(stage1))
    stage1 = pickle.loads(stage1_file.read_bytes())
    t_decision, dec = best(lambda: C._decide(s, stage1, model.far, thr, opts), reps)
    out["decision"] = digest(dec.outlier, dec.frame_translations, dec.points)
    out["decision_info"] = repr(dec.info)

    def apply():
        removal = decide_removal(s, dec.outlier, model.far & (opts.far_points == "drop"), opts.min_track_length,
                                 stage1.outlier)
        cleaned, errors = write_back(rec, s, dec.frame_translations, dec.points, removal)
        return removal, cleaned, errors

    t_apply, (removal, cleaned, errors) = best(apply, reps)
    folder = work / f"out_{tag}"
    t_write = time.perf_counter()
    write_reconstruction(cleaned, folder, "bin", overwrite=True)
    t_write = time.perf_counter() - t_write
    files = {f: hashlib.sha256((folder / f).read_bytes()).hexdigest()[:16] for f in sorted(os.listdir(folder))}
    out["apply"] = digest(removal.observations, removal.points, removal.reason, errors) + str(files)
    print(f"{tag}: read {t_read:.3f}  unpack {t_unpack:.3f}  build {t_build:.3f}  decision {t_decision:.3f}  "
          f"apply {t_apply:.3f}  write {t_write:.3f}")
    ref_file = work / f"fingerprints_{tag}.pkl"
    if mode == "record":
        ref_file.write_bytes(pickle.dumps(out))
        print(f"recorded {ref_file}")
        return 0
    ref = pickle.loads(ref_file.read_bytes())
    diff = [k for k in out if out[k] != ref.get(k)]
    for k in out:
        print(k, "identical" if k not in diff else "DIFFERS")
    return 1 if diff else 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("mode", choices=("record", "check"))
    ap.add_argument("model", help="a COLMAP model folder")
    ap.add_argument("--work", type=Path, required=True, help="folder for stage 1, the fingerprints and the output")
    ap.add_argument("--tag", default="model", help="name of this model's files in --work")
    ap.add_argument("--reps", type=int, default=2, help="calls per stage (the best is reported)")
    args = ap.parse_args()
    args.work.mkdir(parents=True, exist_ok=True)
    return run(args.mode, args.model, args.work, args.tag, args.reps)


if __name__ == "__main__":
    sys.exit(main())
