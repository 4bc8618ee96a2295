"""Smoke test of the benchmark programs: each runs with --quick on a tiny input; outputs complete and well-formed.

Benchmarks measure: nothing here checks a timing or a quality figure, only that
every table row and JSON field the README quotes is produced.
"""

import json
import pickle
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SAMPLE = ROOT / "sample_scenes" / "synthetic_outliers" / "sparse"


def _outputs(out: Path, name: str) -> tuple[dict, str]:
    js, md = out / f"{name}.json", out / f"{name}.md"
    assert js.is_file() and md.is_file()
    data = json.loads(js.read_text())
    assert data["benchmark"] == name and "machine" in data and data["machine"]["cpus"] >= 1
    text = md.read_text()
    assert text.count("\n|") >= 3  # header, rule, at least one row
    return data, text


def test_import_vgg(tmp_path, data_dir):
    from colmap_linf.benchmarks import import_vgg

    import_vgg.main(["--data", str(data_dir), "--out", str(tmp_path), "-q"])
    data, text = _outputs(tmp_path, "import_vgg")
    assert data["sequences"]["dinosaur"]["check"]["points"] == 4983
    assert data["sequences"]["model_house"]["check"]["observations"] == 2846
    for seq in ("dinosaur", "model_house"):
        assert (tmp_path / seq / "sparse" / "points3D.bin").is_file()


def test_dinosaur_quick(tmp_path, data_dir):
    from colmap_linf.benchmarks import dinosaur

    dinosaur.main(["--data", str(data_dir), "--out", str(tmp_path), "--quick", "--limit-tracks", "250", "-q"])
    data, text = _outputs(tmp_path, "dinosaur")
    assert set(data["runs"]) == {"l1", "colmap_filter"}
    l1 = data["runs"]["l1"]
    for key in ("removed_image_points", "removed_scene_points", "max_linf_error_px_original", "seconds"):
        assert key in l1
    assert l1["programs"] and all(p["backend"] in ("fast", "clarabel", "highs") for p in l1["programs"])
    assert data["input"]["scene_points"] <= 250
    assert "| l1 |" in text and "| COLMAP BA + filter" in text


def test_injection_quick(tmp_path):
    from colmap_linf.benchmarks import injection

    injection.main(["--out", str(tmp_path), "--quick", "--corridor-points", "100", "--estimators", "l1,nosuch",
                    "-q"])
    data, text = _outputs(tmp_path, "injection")
    methods = {r["method"] for r in data["rows"]}
    assert "l1" in methods and "colmap_filter" in methods
    assert "nosuch" in data["skipped"] and "nosuch" in text
    assert len(data["rows"]) == 2 * len(methods)  # S in {20, 200}, a = 5
    for r in data["rows"]:
        assert r["repetitions"] == 2 and r["S_used"] <= r["measurements"] // 4
        for k in ("tp_mean", "tp_std", "fp_mean", "accuracy_mean", "seconds_mean"):
            assert r[k] is not None


def test_real_models_quick(tmp_path):
    from colmap_linf.benchmarks import real_models

    real_models.main(["--models", str(SAMPLE), "--out", str(tmp_path), "--quick", "--baselines", "colmap_filter",
                      "--estimators", "l1", "-q"])
    data, _ = _outputs(tmp_path, "real_models")
    (model,) = data["models"]
    assert model["injected"] == round(0.05 * model["observations"])
    for m in ("l1", "colmap_filter"):
        v = model["methods"][m]
        expected_keys = {"precision", "recall", "genuine_kept", "centre_change", "seconds"}
        assert set(v) >= expected_keys


def test_maxcon_quick(tmp_path):
    from colmap_linf.benchmarks import hyperplane_fitting

    hyperplane_fitting.main(["--out", str(tmp_path), "--quick", "--instances", "2", "--n", "30", "--mip-time-limit",
                             "1", "--estimators", "l1,irlp,nosuch", "-q"])
    data, text = _outputs(tmp_path, "maxcon")
    assert [r["outlier_ratio"] for r in data["rows"]] == [0.1, 0.4, 0.7]
    assert data["methods"] == ["l1", "irlp", "ransac", "mip"] and data["skipped"] == ["nosuch"]
    for r in data["rows"]:
        for m in ("l1", "irlp", "ransac", "mip"):
            assert r[m]["runs"] == 2 and 0 <= r[m]["consensus_mean"] <= 30
        # the MIP's proven upper bound is never below its own incumbent; gaps are measured against both
        assert r["mip"]["bound_mean"] >= r["mip"]["consensus_mean"] - 1
        assert 0 <= r["mip"]["optimal_runs"] <= 2
        for m in ("l1", "irlp", "ransac"):
            assert r[m]["gap_to_mip_mean"] == r["mip"]["consensus_mean"] - r[m]["consensus_mean"]
            assert r[m]["gap_to_bound_mean"] >= r[m]["gap_to_mip_mean"] - 1
    assert "MIP bound" in text and "irlp gap" in text and "nosuch" in text


@pytest.mark.parametrize("script", ["bench_maxcon.py"])
def test_script_entry_runs(tmp_path, script):
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / script), "--quick", "--instances", "1", "--n", "40",
                          "--mip-time-limit", "1", "--estimators", "l1", "--out", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert "| outliers |" in out.stdout


def test_detection_target_table_says_what_is_missed_and_by_how_much():
    from colmap_linf.benchmarks.detection import target_table

    def row(seed, rc, kc, rf, kf, shift=0.0):
        fit = {"median_in": 1.0, "median_out": 1.0, "p95_in": 2.0, "p95_out": 2.0}
        return {"model": "m", "protocol": "P1", "a": 5.0, "seed": seed,
                "bounds": {"oracle": {"recall": 1.0}, "two_view_bound_recall": 0.98},
                "methods": {"clean": {"recall": rc, "genuine_kept": kc, "shift_max": shift, "fit": fit},
                            "colmap_filter": {"recall": rf, "genuine_kept": kf, "shift_max": 0.01}}}

    met = target_table([row(0, 0.97, 0.995, 0.95, 0.99), row(1, 0.96, 0.993, 0.94, 0.98)])
    assert "| yes |" in met.splitlines()[-1] and "0.965 / 0.994" in met
    rows = [row(0, 0.93, 0.995, 0.95, 0.99), row(1, 0.93, 0.985, 0.95, 0.99, shift=0.04)]
    missed = target_table(rows).splitlines()[-1]
    assert "| no |" in missed
    # means over the seeds: recall 0.930 against the filter's 0.950, kept 0.990 (not short), shift 0.02 vs 0.01
    assert missed.split("|")[-2].strip() == "recall -0.0200, recall -0.020 vs 0.95, shift x2.00"


def test_stage_fingerprints_record_then_check(tmp_path):
    """scripts/bench_stages.py: ``record`` then ``check`` of the same code finds every stage identical (exit 0);
    a fingerprint that does not match is reported and exits 1."""
    script = [sys.executable, str(ROOT / "scripts" / "bench_stages.py")]
    args = [str(SAMPLE), "--work", str(tmp_path), "--tag", "sample", "--reps", "1"]
    rec = subprocess.run(script + ["record", *args], capture_output=True, text=True, timeout=300)
    assert rec.returncode == 0, rec.stderr
    ok = subprocess.run(script + ["check", *args], capture_output=True, text=True, timeout=300)
    assert ok.returncode == 0, ok.stderr
    stages = ("unpack", "threshold", "build", "decision", "decision_info", "apply")
    assert [f"{k} identical" for k in stages] == [ln for ln in ok.stdout.splitlines() if ln.split(" ")[0] in stages]
    ref = tmp_path / "fingerprints_sample.pkl"
    fp = pickle.loads(ref.read_bytes())
    fp["build"] = "0" * 16
    ref.write_bytes(pickle.dumps(fp))
    bad = subprocess.run(script + ["check", *args], capture_output=True, text=True, timeout=300)
    assert bad.returncode == 1 and "build DIFFERS" in bad.stdout


def test_kernels_bench_runs_every_path_on_the_same_lp():
    """scripts/bench_kernels.py: one row per kernel path, the same iterations and objective (the same solver)."""
    pytest.importorskip("numba")
    pytest.importorskip("colmap_linf._ckernels")
    out = subprocess.run([sys.executable, str(ROOT / "scripts" / "bench_kernels.py"), "--rounds", "1", str(SAMPLE)],
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    rows = [[c.strip() for c in ln.strip("|").split("|")] for ln in out.stdout.splitlines()[2:] if ln.startswith("|")]
    assert [r[2] for r in rows] == ["c", "numba", "numpy"] and all(r[7] == "fast" for r in rows)
    assert rows[0][5:7] == rows[1][5:7] == rows[2][5:7]
