"""scripts/bench_speed.py reads `clean`'s printed summary correctly (no timing is asserted)."""

import importlib.util
import json

from conftest import ROOT

SAMPLE = ROOT / "sample_scenes" / "synthetic_outliers" / "sparse"


def load_bench():
    spec = importlib.util.spec_from_file_location("bench_speed", ROOT / "scripts" / "bench_speed.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_clean_run_parsed_from_the_summary(tmp_path):
    bench = load_bench()
    r = bench.run_clean(SAMPLE, tmp_path, ["--report", str(tmp_path / "report.json")])
    assert r["rc"] == 0, r["stderr_tail"]
    report = json.loads((tmp_path / "report.json").read_text())
    counts = report["counts"]
    assert r["observations"] == counts["observations_before"]
    assert r["removed"] == counts["observations_before"] - counts["observations_after"]
    assert {"read", "unpack", "build", "solve", "decision", "apply", "total", "write"} <= set(r["timings"])
    assert r["outside_s"] == r["wall_s"] - r["timings"]["total"]
    assert r["peak_mb"] > 0


def test_summary_table_and_targets():
    bench = load_bench()
    rnd = {"clean": {"rc": 0, "wall_s": 3.0, "peak_mb": 300.0, "load1": 1.0, "timings": {"total": 2.0},
                     "outside_s": 1.0, "observations": 10, "removed": 1},
           "ba": {"rc": 0, "wall_s": 2.0, "peak_mb": 100.0, "load1": 1.0}}
    case = {"name": "synthetic-45k", "rounds": [rnd, rnd, rnd]}
    case["summary"] = bench.summarize(case)
    assert case["summary"]["clean"]["ratio"] == 1.5
    line = bench.table([case]).splitlines()[-1]
    assert "| <= 1.0x | no: 1.50x the target |" in line
    real = {"name": "drone_indoor_tello", "rounds": [rnd], "summary": case["summary"]}
    assert "| <= 1.5x | yes |" in bench.table([real]).splitlines()[-1]
