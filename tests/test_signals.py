"""SIGINT / SIGTERM during a solve: no output folder, non-zero exit, one error line (no timing assertions)."""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harden_helpers import ROOT, copy_model, env, real_model, tree_checksums  # noqa: E402


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_during_solve_leaves_nothing(sig, tmp_path):
    model = copy_model(real_model("drone_indoor_tello"), tmp_path / "model")  # ~20k observations: seconds
    before = tree_checksums(model)
    out = tmp_path / "out" / "clean"
    proc = subprocess.Popen([sys.executable, "-m", "colmap_linf.cli", "clean", str(model), "-o", str(out)],
                            cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    lines = []
    for line in proc.stderr:  # "sigma = ..." is logged right before the components are solved
        lines.append(line)
        if "sigma =" in line:
            break
    assert proc.poll() is None, "".join(lines)
    proc.send_signal(sig)
    try:
        _, err = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        pytest.fail("the process did not stop after the signal")
    errors = [ln for ln in err.splitlines() if ln.strip() and not ln.startswith("[colmap-linf]")]
    assert proc.returncode == 128 + sig
    assert len(errors) == 1 and f"interrupted by {sig.name}" in errors[0] and "nothing was written" in errors[0]
    assert not out.exists()
    assert not out.parent.exists() or list(out.parent.iterdir()) == []
    assert tree_checksums(model) == before


def test_signal_while_writing_never_leaves_partial_output(tmp_path):
    """Whatever the moment, the output is either complete (re-reads) or absent, and no temp folder is left.

    The signal is sent only once the handlers are in place ("sigma = ..." is logged by the worker thread,
    after they are installed), then after a growing delay (solve, apply, write, rename). An absent output
    must come with the handler's exit status and line, which proves the commit gate closed: a default
    SIGTERM (no handler) would also leave no folder, and must not pass.
    """
    import time

    from colmap_linf.colmap_io import read_reconstruction

    model = copy_model(ROOT / "sample_scenes" / "synthetic_outliers" / "sparse", tmp_path / "model")
    outcomes = set()
    for k, delay in enumerate((0.0, 0.5, 1.0, 1.5, 2.5)):
        out = tmp_path / f"o{k}" / "clean"
        proc = subprocess.Popen([sys.executable, "-m", "colmap_linf.cli", "clean", str(model), "-o", str(out)],
                                cwd=ROOT, env=env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        head = []
        for line in proc.stderr:
            head.append(line)
            if "sigma =" in line:
                break
        assert proc.poll() is None, "".join(head)
        time.sleep(delay)
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=60)
        leftovers = [p.name for p in out.parent.iterdir() if p.name != "clean"] if out.parent.exists() else []
        assert leftovers == []
        if out.exists():
            assert read_reconstruction(out).num_reg_images() == 12
            if proc.returncode == 128 + signal.SIGTERM:  # the signal came after the rename
                assert f"interrupted by SIGTERM: the cleaned model was written to {out}" in err, err
            outcomes.add("complete")
        else:
            assert proc.returncode == 128 + signal.SIGTERM, err
            assert "interrupted by SIGTERM: nothing was written" in err
            outcomes.add("absent")
    assert "absent" in outcomes
