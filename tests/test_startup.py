"""Start-up: building the command line (``--help``) imports no heavy module; the static choices match the registries.

The laziness is checked on ``sys.modules`` of a fresh interpreter, not by timing (timings are the benchmark's:
scripts/bench_speed.py and docs/fast_solver.md, "Start-up").
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import ROOT

HEAVY = ("numpy", "scipy", "pycolmap", "numba", "llvmlite", "open3d", "dask", "distributed", "matplotlib", "rich",
         "clarabel", "highspy", "cvxpy")

PROBE = """
import json, sys
from colmap_linf.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))
"""


def imported_after(*args) -> set[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", PROBE, *args], capture_output=True, text=True, cwd=ROOT, env=env,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    return set(json.loads(proc.stdout.strip().splitlines()[-1]))


@pytest.mark.parametrize("args", [["--help"], ["--version"], ["clean", "--help"], ["view", "--help"],
                                  ["inspect", "--help"], ["clean-many", "--help"], ["bench", "--help"]])
def test_help_imports_nothing_heavy(args):
    mods = imported_after(*args)
    assert "colmap_linf" in mods  # the probe really ran the package
    assert not mods & set(HEAVY), sorted(mods & set(HEAVY))


THREAD_PROBE = """
import json, sys, threading
where = {}

def hook(event, args):
    if event == "import" and args[0] == "colmap_linf.pipeline.clean" and args[0] not in where:
        where[args[0]] = threading.current_thread().name

sys.addaudithook(hook)
from colmap_linf.cli import main
try:
    main(sys.argv[1:])
except SystemExit:
    pass
print(json.dumps(where))
"""


def test_clean_imports_the_pipeline_in_the_main_thread(tmp_path):
    """``clean`` runs in a worker thread (for Ctrl-C) but imports the pipeline in the main thread first: the
    imports' long-lived objects then stay out of the worker's malloc arena (cli/clean_cmd.py; the 1M peak RSS
    was 2,066 MB with the import in the worker, 1,890 MB without, scripts/bench_speed.py)."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    sample = ROOT / "sample_scenes" / "synthetic_outliers" / "sparse"
    proc = subprocess.run([sys.executable, "-c", THREAD_PROBE, "clean", str(sample), "-o", str(tmp_path / "out"),
                           "-q"], capture_output=True, text=True, cwd=ROOT, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr
    where = json.loads(proc.stdout.strip().splitlines()[-1])
    assert where == {"colmap_linf.pipeline.clean": "MainThread"}


def test_package_import_is_light_and_the_api_still_there():
    code = ("import sys, json, colmap_linf; light = sorted({m.split('.')[0] for m in sys.modules}); "
            "clean = colmap_linf.clean; opts = colmap_linf.CleanOptions(); "
            "print(json.dumps([light, clean.__module__, type(opts).__name__]))")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    light, module, name = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not set(light) & set(HEAVY)
    assert (module, name) == ("colmap_linf.pipeline.clean", "CleanOptions")


def test_static_choices_match_the_registries():
    from colmap_linf.cli.options import SOLVER_NAMES, estimator_names
    from colmap_linf.estimators import names
    from colmap_linf.solvers import BACKENDS

    assert estimator_names() == names() == sorted(names())
    assert {"l1", "linf", "dk", "sh", "kk", "prox"} <= set(names())
    assert sorted(SOLVER_NAMES) == sorted(BACKENDS)


SAMPLE = ROOT / "sample_scenes" / "synthetic_outliers" / "sparse"


def run_cli(*args, fast_exit: bool):
    env = {**os.environ, "PYTHONPATH": str(ROOT), "COLMAP_LINF_FAST_EXIT": "1" if fast_exit else "0"}
    return subprocess.run([sys.executable, "-m", "colmap_linf.cli", *map(str, args)], capture_output=True, text=True,
                          cwd=ROOT, env=env, timeout=300)


def test_exit_without_teardown_loses_nothing(tmp_path):
    """``clean`` skips the interpreter's teardown (os._exit): same status, output, report and files as without."""
    runs = {}
    for fast in (True, False):
        out, report = tmp_path / f"out_{fast}", tmp_path / f"report_{fast}.json"
        proc = run_cli("clean", SAMPLE, "-o", out, "--report", report, fast_exit=fast)
        assert proc.returncode == 0, proc.stderr
        runs[fast] = (proc, out, json.loads(report.read_text()))
    (p1, out1, rep1), (p0, out0, rep0) = runs[True], runs[False]
    strip = [ln for ln in p1.stdout.splitlines() if not ln.startswith("seconds:")]
    assert strip == [ln for ln in p0.stdout.splitlines() if not ln.startswith("seconds:")]
    # the summary's last line (its value varies run to run, so only its presence is compared): nothing was cut off
    assert any(ln.startswith("seconds:") for ln in p1.stdout.splitlines())
    assert sorted(f.name for f in out1.iterdir()) == sorted(f.name for f in out0.iterdir())
    for f in out1.iterdir():
        assert f.read_bytes() == (out0 / f.name).read_bytes(), f.name
    assert rep1["removed_observations"] == rep0["removed_observations"]
    # stdout as a pipe, everything on it: the JSON is complete
    proc = run_cli("clean", SAMPLE, "-o", tmp_path / "out_json", "--json", fast_exit=True)
    assert proc.returncode == 0
    assert json.loads(proc.stdout)["removed_observations"] == rep1["removed_observations"]
    # an error: the one line on stderr and the status
    proc = run_cli("clean", SAMPLE, "-o", out1, fast_exit=True)
    assert proc.returncode == 1
    assert proc.stderr.strip().splitlines()[-1].startswith("Error: output folder")


def test_the_install_built_the_compiled_kernels():
    """The README's install compiles colmap_linf._ckernels (setup.py; optional there, so that an install without a
    C compiler still works, on numba or numpy): this checkout's must have been built."""
    import colmap_linf._ckernels as ck

    assert callable(ck.assemble) and callable(ck.triangulation_sums)
    source = ROOT / "colmap_linf" / "_ckernels.c"
    built = Path(ck.__file__)
    if built.parent == source.parent:  # an in-place (editable) build: rebuilt since the source last changed?
        assert built.stat().st_mtime >= source.stat().st_mtime, "rebuild: python setup.py build_ext --inplace"


def test_clean_runs_without_numba_when_the_kernels_are_compiled(tmp_path):
    """With the compiled kernels a ``clean`` never imports numba or llvmlite (their import, registries and cache
    loads were about 0.5 s of every process: docs/fast_solver.md, "Start-up")."""
    pytest.importorskip("colmap_linf._ckernels")
    sample = ROOT / "sample_scenes" / "synthetic_outliers" / "sparse"
    env = {k: v for k, v in os.environ.items() if k != "COLMAP_LINF_FAST_KERNELS"}
    proc = subprocess.run([sys.executable, "-c", PROBE, "clean", str(sample), "-o", str(tmp_path / "out"), "-q"],
                          capture_output=True, text=True, cwd=ROOT, env={**env, "PYTHONPATH": str(ROOT)}, timeout=300)
    assert proc.returncode == 0, proc.stderr
    mods = set(json.loads(proc.stdout.strip().splitlines()[-1]))
    assert "colmap_linf" in mods and "pycolmap" in mods  # the probe really cleaned
    assert not mods & {"numba", "llvmlite"}, sorted(mods & {"numba", "llvmlite"})
