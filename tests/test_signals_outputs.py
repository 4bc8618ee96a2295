"""Ctrl-C / SIGTERM after the model is committed: the one error line says exactly what exists.

The signal is sent from inside a writer (report, plots, PLY, a clean-many model), which then
waits until the main thread has closed the commit gate: deterministic, no sleeps against a race.
Each run is a real subprocess, so the exit status is the real ``os._exit(128 + signal)``.
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
from harden_helpers import ROOT, copy_model, env, tree_checksums  # noqa: E402

SAMPLE = ROOT / "sample_scenes" / "synthetic_outliers" / "sparse"

DRIVER = r"""
import os, signal, sys, time
sys.path.insert(0, {root!r})
from colmap_linf import interrupt, parallel
from colmap_linf.pipeline import batch
from colmap_linf.cli import main, output, plots, ply

sig, where = int(sys.argv[1]), sys.argv[2]

def signal_and_wait():
    os.kill(os.getpid(), sig)
    deadline = time.monotonic() + 30
    while interrupt.requested() is None and time.monotonic() < deadline:
        time.sleep(0.01)

def hook(module, name, when=lambda *a: True):
    orig = getattr(module, name)
    def patched(*args, **kw):
        if when(*args):
            signal_and_wait()
        return orig(*args, **kw)
    setattr(module, name, patched)

parallel.make_executor = lambda *a, **k: parallel.SerialExecutor()  # no Dask cluster in this driver
if where == "report":
    hook(output, "write_report")
elif where == "plots":
    hook(plots, "write_plots")
elif where == "ply":
    hook(ply, "export_clean_ply")
elif where == "second-model":
    hook(batch, "clean_one", when=lambda job, *a: job.name.startswith("m1"))
elif where == "summary":
    hook(batch, "summary_table")
main(sys.argv[3:])
"""


def run_with_signal(tmp_path, sig, where, args):
    script = tmp_path / "driver.py"
    script.write_text(DRIVER.format(root=str(ROOT)))
    proc = subprocess.run([sys.executable, str(script), str(int(sig)), where, *map(str, args)], cwd=ROOT, env=env(),
                          capture_output=True, text=True, timeout=300)
    errors = [ln for ln in proc.stderr.splitlines() if ln.strip() and not ln.startswith("[colmap-linf]")]
    return proc, errors


def no_temporaries(*folders):
    for f in folders:
        if f.exists():
            assert not [p.name for p in f.iterdir() if ".tmp-" in p.name], list(f.iterdir())


@pytest.fixture()
def model(tmp_path):
    return copy_model(SAMPLE, tmp_path / "model")


# where the signal comes -> (outputs written, outputs not written); order of work: model, PLY, plots, report
CASES = {
    "ply": ({"the cleaned model"}, {"the PLY files", "the plots", "the report"}),
    "plots": ({"the cleaned model", "the PLY files"}, {"the plots", "the report"}),
    "report": ({"the cleaned model", "the PLY files", "the plots"}, {"the report"}),
}


@pytest.mark.parametrize("where", sorted(CASES))
def test_signal_after_the_model_says_what_was_written(tmp_path, model, where):
    sig = signal.SIGINT if where != "plots" else signal.SIGTERM
    before = tree_checksums(model)
    work = tmp_path / "o"
    paths = {"the cleaned model": work / "clean", "the report": work / "r.json", "the plots": work / "plots",
             "the PLY files": work / "ply"}
    proc, errors = run_with_signal(tmp_path, sig, where, [
        "clean", model, "-o", paths["the cleaned model"], "--report", paths["the report"], "--plots",
        paths["the plots"], "--export-ply", paths["the PLY files"], "-q"])
    assert proc.returncode == 128 + sig, proc.stderr
    assert len(errors) == 1, proc.stderr
    line = errors[0]
    assert line.startswith(f"Error: interrupted by {sig.name}: ") and "nothing was written" not in line, line
    written, missing = CASES[where]
    for label in written:
        assert f"{label} was written to {paths[label]}" in line, line
    for label in missing:
        assert f"{label} ({paths[label]})" in line, line
    assert line.endswith("were not written") or line.endswith("was not written"), line
    # and the file system agrees: what is said written is complete, the rest absent
    from colmap_linf.colmap_io import read_reconstruction

    assert read_reconstruction(paths["the cleaned model"]).num_reg_images() == 12
    assert paths["the report"].exists() == ("the report" in written)
    for label, names in (("the plots", {"reprojection_errors.png", "removed_per_image.png", "camera_shift.png"}),
                         ("the PLY files", {"kept.ply", "removed.ply"})):
        have = {p.name for p in paths[label].iterdir()} if paths[label].exists() else set()
        assert have == (names if label in written else set()), (label, have)
    no_temporaries(work)
    assert tree_checksums(model) == before


def _many_inputs(tmp_path):
    for k in range(2):
        copy_model(SAMPLE, tmp_path / "in" / f"m{k}" / "sparse")
    return str(tmp_path / "in" / "*" / "sparse")


def test_clean_many_signal_between_models(tmp_path):
    out = tmp_path / "many"
    proc, errors = run_with_signal(tmp_path, signal.SIGINT, "second-model",
                                   ["clean-many", _many_inputs(tmp_path), "-o", out, "--sigma", "2", "-q"])
    assert proc.returncode == 130, proc.stderr
    assert len(errors) == 1, proc.stderr
    line = errors[0]
    m0, m1 = out / "m0_sparse", out / "m1_sparse"
    assert f"m0_sparse's model was written to {m0 / 'sparse'}" in line, line
    assert f"m0_sparse's report was written to {m0 / 'report.json'}" in line, line
    for label, path in (("m1_sparse's model", m1 / "sparse"), ("m1_sparse's report", m1 / "report.json"),
                        ("the summary", out / "summary.json")):
        assert f"{label} ({path})" in line, line
    assert (m0 / "sparse").is_dir() and json.loads((m0 / "report.json").read_text())["counts"]
    assert not (m1 / "sparse").exists() and not (m1 / "report.json").exists()
    assert not (out / "summary.json").exists() and not (out / "summary.md").exists()
    no_temporaries(out, m0, m1)


def test_clean_many_signal_while_summarising(tmp_path):
    out = tmp_path / "many"
    proc, errors = run_with_signal(tmp_path, signal.SIGTERM, "summary",
                                   ["clean-many", _many_inputs(tmp_path), "-o", out, "--sigma", "2", "-q"])
    assert proc.returncode == 143, proc.stderr
    assert len(errors) == 1 and errors[0].endswith(f"the summary ({out / 'summary.json'}) was not written"), errors
    assert not (out / "summary.json").exists() and not (out / "summary.md").exists()
    no_temporaries(out)


def test_clean_partitioned_signal_during_report(tmp_path, model):
    out, report = tmp_path / "p" / "clean", tmp_path / "p" / "r.json"
    proc, errors = run_with_signal(tmp_path, signal.SIGINT, "report", [
        "clean-partitioned", model, "-o", out, "--report", report, "--max-frames", "6",
        "--final-pass", "none", "-q"])
    assert proc.returncode == 130, proc.stderr
    assert errors == [f"Error: interrupted by SIGINT: the cleaned model was written to {out}; the report ({report}) "
                      f"was not written"], proc.stderr
    assert out.is_dir() and not report.exists()
    no_temporaries(out.parent)


def test_every_extra_output_goes_through_the_commit_gate(tmp_path, monkeypatch):
    """Once a signal closed the gate, the report, a folder of plots and a clean-many summary are not written
    (and leave no temporary): they are complete or absent, never partial."""
    from colmap_linf import interrupt
    from colmap_linf.cli import output

    monkeypatch.setitem(interrupt._state, "signal", signal.SIGINT)
    with pytest.raises(interrupt.Interrupted):
        output.write_report(tmp_path / "r.json", {"a": 1})
    with pytest.raises(interrupt.Interrupted):
        interrupt.write_text_atomic(tmp_path / "summary.json", "[]")
    with pytest.raises(interrupt.Interrupted), interrupt.staged_folder(tmp_path / "plots") as tmp:
        (tmp / "a.png").write_bytes(b"x")
    assert list(tmp_path.iterdir()) == []
    monkeypatch.setitem(interrupt._state, "signal", None)
    output.write_report(tmp_path / "r.json", {"a": 1})
    with interrupt.staged_folder(tmp_path / "plots") as tmp:
        (tmp / "a.png").write_bytes(b"x")
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["a.png", "plots", "r.json"]
