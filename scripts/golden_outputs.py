#!/usr/bin/env python
"""Record (or check) the exact bytes that ``colmap-linf`` writes for a set of runs.

Written for the restructuring of the package (issue 16): "behaviour does not
change" is checked as byte-identical output models. Each case is one command
line, run as a user runs it (a subprocess of ``colmap-linf``), on the sample
scene or a real model in ../shared/data. For each case the record holds the
SHA-256 of every file written and a digest of the removed observations; the
record also holds the versions of the numerical libraries and the BLAS
kernels, since a different numpy or BLAS kernel may change the last bit of a
coordinate. The kernels OpenBLAS picks depend on the CPU (seen: on an AMD
EPYC (znver2) 3 of the 17 cases wrote other bytes than on the Intel Xeon of
the first record, with the same libraries, and clean-partitioned removed 519
observations instead of 507; on a Zen 4 EPYC (znver4), whose AVX-512 kernels
OpenBLAS picks, it removed 507 again). So on an x86-64 CPU with AVX2 every
case runs with ``OPENBLAS_CORETYPE=Haswell`` (:func:`blas_kernels`): on that
Zen 4 all 18 cases then wrote the bytes of the znver2 record, numba's code
compiled for znver4 (its kernels do not depend on the CPU: no fast-math, no
contraction).

``tests/test_identical_outputs.py`` reruns the cases against the record. The
first record was written by the code before the restructuring (commit
e0e1101); the one in ``tests/data/golden_outputs.json`` now is the code of
session 6, which changed the interior point's last iterations (the centring
floor ``fast_ipm.MU_FLOOR``) and sums the observation passes of large LPs
chunk by chunk (``solvers/_chunks.py``)::

    python scripts/golden_outputs.py --write tests/data/golden_outputs.json
    python scripts/golden_outputs.py --check tests/data/golden_outputs.json
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import platform
import subprocess
import sys
import tempfile
from importlib import metadata
from pathlib import Path
from typing import NamedTuple

REPO = Path(__file__).resolve().parents[1]
SAMPLE = "sample_scenes/synthetic_outliers/sparse"
TABLE = "../shared/data/table_ar_text/sparse/0"
TELLO = "../shared/data/drone_indoor_tello/sparse/0"

# name -> (input, colmap-linf arguments after the input; OUT is the output folder)
CASES: dict[str, tuple[str, list[str]]] = {
    "sample_default": (SAMPLE, ["clean", "IN", "-o", "OUT"]),
    "sample_txt": (SAMPLE, ["clean", "IN", "-o", "OUT", "--format", "txt"]),
    "sample_refine": (SAMPLE, ["clean", "IN", "-o", "OUT", "--refine"]),
    "sample_sigma2_estimator_rule": (SAMPLE, ["clean", "IN", "-o", "OUT", "--sigma", "2", "--decision", "estimator"]),
    "sample_fix_cameras": (SAMPLE, ["clean", "IN", "-o", "OUT", "--fix-cameras"]),
    "sample_far_drop": (SAMPLE, ["clean", "IN", "-o", "OUT", "--far-points", "drop", "--min-tri-angle", "2"]),
    "sample_clarabel": (SAMPLE, ["clean", "IN", "-o", "OUT", "--solver", "clarabel"]),
    "sample_highs": (SAMPLE, ["clean", "IN", "-o", "OUT", "--solver", "highs"]),
    "sample_linf": (SAMPLE, ["clean", "IN", "-o", "OUT", "--estimator", "linf"]),
    "sample_dk": (SAMPLE, ["clean", "IN", "-o", "OUT", "--estimator", "dk", "--sigma", "2"]),
    "sample_irlp": (SAMPLE, ["clean", "IN", "-o", "OUT", "--estimator", "irlp", "--sigma", "2"]),
    "sample_sh": (SAMPLE, ["clean", "IN", "-o", "OUT", "--estimator", "sh", "--sigma", "2"]),
    "sample_kk": (SAMPLE, ["clean", "IN", "-o", "OUT", "--estimator", "kk", "--num-outliers", "300"]),
    "sample_olsson": (SAMPLE, ["clean", "IN", "-o", "OUT", "--estimator", "olsson", "--sigma", "2"]),
    "sample_prox": (SAMPLE, ["clean", "IN", "-o", "OUT", "--estimator", "prox", "--sigma", "2",
                             "--x-step", "numpy", "--prox-iterations", "300"]),
    "sample_partitioned": (SAMPLE, ["clean-partitioned", "IN", "-o", "OUT", "--max-frames", "6"]),
    "table_default": (TABLE, ["clean", "IN", "-o", "OUT"]),
    "tello_default": (TELLO, ["clean", "IN", "-o", "OUT"]),
}

LIBRARIES = ("numpy", "scipy", "pycolmap", "clarabel", "highspy")


def fast_kernels() -> str:
    """``compiled`` when ``fast`` has kernels (the compiled extension, or numba's: the same bits), else ``numpy``
    (its numpy path sums in another order)."""
    from colmap_linf.solvers import fast_ipm

    return "numpy" if fast_ipm.load_kernels() is None else "compiled"


def blas_kernels() -> str | None:
    """The OpenBLAS kernels the cases run with: ``Haswell`` (AVX2) on an x86-64 CPU that has AVX2, set through
    ``OPENBLAS_CORETYPE`` in each case's environment, so that the bytes do not depend on which x86-64 CPU ran
    them; None elsewhere (OpenBLAS picks)."""
    if platform.machine() not in ("x86_64", "AMD64"):
        return None
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return None
    return "Haswell" if " avx2" in flags and " fma" in flags else None


def environment() -> dict:
    """What the last bit of a coordinate may depend on."""
    env = {"python": platform.python_version(), "machine": platform.machine(), "blas_kernels": blas_kernels(),
           "fast_kernels": fast_kernels()}
    for lib in LIBRARIES:
        try:
            env[lib] = metadata.version(lib)
        except metadata.PackageNotFoundError:
            env[lib] = None
    return env


class Removed(NamedTuple):
    """The (image id, 2D point index) pairs that lost their 3D point."""

    count: int
    sha256: str  # of the (count, 2) int64 pairs, sorted
    pairs: str  # "image_id:point2D_idx" joined by spaces (compared as sets off the record's environment)


def removed_digest(src: Path, dst: Path) -> Removed:
    """:class:`Removed` for the pairs observed in ``src`` and not in ``dst``."""
    import numpy as np

    from colmap_linf.colmap_io import read_reconstruction, scene_from_reconstruction

    def observed(path) -> np.ndarray:
        scene = scene_from_reconstruction(read_reconstruction(path))
        return scene.image_ids[scene.obs_image].astype(np.int64) * (1 << 32) + scene.obs_point2D_idx

    gone = np.setdiff1d(observed(src), observed(dst))  # sorted, as the pairs were
    pairs = np.stack([gone >> 32, gone & ((1 << 32) - 1)], axis=1).astype(np.int64).reshape(-1, 2)
    return Removed(len(pairs), hashlib.sha256(pairs.tobytes()).hexdigest(),
                   " ".join(f"{i}:{j}" for i, j in pairs.tolist()))


def run_case(name: str, workdir: Path, pin_blas: bool = True) -> dict:
    """Run one case; return the SHA-256 of each file written and the removed-observation digest (``pin_blas``:
    with the kernels of :func:`blas_kernels`; False: those OpenBLAS picks here, as an in-process run gets)."""
    src, args = CASES[name]
    src_path = (REPO / src).resolve()
    out = workdir / name
    argv = [str(src_path) if a == "IN" else str(out) if a == "OUT" else a for a in args]
    exe = Path(sys.executable).with_name("colmap-linf")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "colmap_linf.cli"]
    env = {**os.environ, "PYTHONHASHSEED": "0", "PYTHONPATH": str(REPO)}  # this checkout's code
    if pin_blas and blas_kernels() is not None:
        env["OPENBLAS_CORETYPE"] = blas_kernels()
    proc = subprocess.run(cmd + argv + ["--quiet"], cwd=REPO, capture_output=True, text=True, env=env)
    if proc.returncode != 0:
        raise RuntimeError(f"{name}: exit {proc.returncode}: {proc.stderr.strip()[-500:]}")
    files = {p.relative_to(out).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
             for p in sorted(out.rglob("*")) if p.is_file()}
    removed = removed_digest(src_path, out)
    return {"files": files, "removed": removed.count, "removed_sha256": removed.sha256,
            "removed_pairs": removed.pairs}


def main(write: Path | None = None, check: Path | None = None, cases: list[str] | None = None) -> int:
    names = cases or list(CASES)
    with tempfile.TemporaryDirectory() as tmp:
        got = {name: run_case(name, Path(tmp)) for name in names}
    if write:
        record = {"environment": environment(), "cases": got}
        write.parent.mkdir(parents=True, exist_ok=True)
        write.write_text(json.dumps(record, indent=1, sort_keys=True) + "\n")
        print(f"wrote {len(got)} cases to {write}")
        return 0
    record = json.loads(check.read_text())
    bad = [n for n in names if got[n] != record["cases"][n]]
    for n in bad:
        print(f"{n}: differs", file=sys.stderr)
    print(f"{len(names) - len(bad)} of {len(names)} cases identical")
    return 1 if bad else 0


if __name__ == "__main__":
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--write", type=Path)
    g.add_argument("--check", type=Path)
    ap.add_argument("--case", action="append", dest="cases", choices=sorted(CASES))
    sys.exit(main(**vars(ap.parse_args())))
