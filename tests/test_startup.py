"""Start-up: building the command line (``--help``) imports no heavy module; the static choices match the registries.

The laziness is checked on ``sys.modules`` of a fresh interpreter, not by timing (timings are the benchmark's:
scripts/bench_speed.py and docs/fast_solver.md, "Start-up").
"""

import json
import os
import subprocess
import sys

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


def test_package_import_is_light_and_the_api_still_there():
    code = ("import sys, json, colmap_linf; light = sorted({m.split('.')[0] for m in sys.modules}); "
            "clean = colmap_linf.clean; opts = colmap_linf.CleanOptions(); "
            "print(json.dumps([light, clean.__module__, type(opts).__name__]))")
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, env=env, timeout=120)
    assert proc.returncode == 0, proc.stderr
    light, module, name = json.loads(proc.stdout.strip().splitlines()[-1])
    assert not set(light) & set(HEAVY)
    assert (module, name) == ("colmap_linf.cleaning", "CleanOptions")


def test_static_choices_match_the_registries():
    from colmap_linf.cli_options import ESTIMATOR_NAMES, SOLVER_NAMES
    from colmap_linf.estimators import ESTIMATORS
    from colmap_linf.solvers import BACKENDS

    assert sorted(ESTIMATOR_NAMES) == sorted(ESTIMATORS)
    assert sorted(SOLVER_NAMES) == sorted(BACKENDS)
