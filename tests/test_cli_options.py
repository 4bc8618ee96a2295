"""Every documented option of clean / clean-many / clean-partitioned has an effect, or is refused.

On a tiny synthetic scene (5 frames, 40 points, 200 observations, 20 gross outliers) so that
even the slow estimators (sh, linf, kk, prox, sh-prox) take a fraction of a second to seconds.
"""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from click.testing import CliRunner

import colmap_linf as cl
from colmap_linf import RemovalReason, colmap_io
from colmap_linf.cli import cli
from colmap_linf.datasets.synthetic import make_scene
from colmap_linf.errors import InputError
from colmap_linf.parallel import SerialExecutor

from conftest import pairs, tree_checksum


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    scene = make_scene(num_frames=5, num_points=40, noise_px=0.5, outlier_ratio=0.1, outlier_offset_px=20.0, seed=7)
    path = tmp_path_factory.mktemp("tiny") / "sparse"
    colmap_io.write_reconstruction(scene.reconstruction, path)
    return path


@pytest.fixture()
def serial_dask(monkeypatch):
    """clean-many / clean-partitioned without a Dask cluster (the option plumbing is under test here)."""
    import colmap_linf.parallel as parallel

    seen = {}

    def fake(workers=None, scheduler=None, serial_if_unset=True):
        seen.update(workers=workers, scheduler=scheduler)
        return SerialExecutor()

    monkeypatch.setattr(parallel, "make_executor", fake)
    return seen


def run(*args):
    return CliRunner().invoke(cli, [str(a) for a in args])


_count = [0]


def clean(tiny, tmp_path, *args, sigma="2"):
    """Run ``clean --json`` on the tiny scene; the parsed report (and the output folder).

    The estimator flags are tested with the estimator's own rule (``--decision estimator``) unless a
    test asks for another decision: the refit stage decides by itself (tests/test_decision.py).
    """
    _count[0] += 1
    out = tmp_path / f"out{_count[0]}"
    decision = [] if "--decision" in args else ["--decision", "estimator"]
    res = run("clean", tiny, "-o", out, "--json", "--sigma", sigma, *decision, *args)
    assert res.exit_code == 0, res.output
    data = json.loads(res.output)
    data["_out"] = out
    return data


def removed(data, reason="outlier"):
    return {(o["image_id"], o["point2D_idx"]) for o in data["removed_observations"] if o["reason"] == reason}


# ------------------------------------------------------------------ clean: each option has its effect
def test_estimator_choice(tiny, tmp_path):
    l1 = clean(tiny, tmp_path)
    linf = clean(tiny, tmp_path, "--estimator", "linf")
    assert l1["estimator"] == "l1" and linf["estimator"] == "linf"
    assert l1["counts"]["removed_outliers"] >= 15 and linf["counts"]["removed_outliers"] == 0


def test_norm(tiny, tmp_path):
    objective = {n: clean(tiny, tmp_path, "--norm", n)["components"][0]["objective"] for n in ("inf", "1", "2")}
    default = clean(tiny, tmp_path)["components"][0]["objective"]
    assert default == pytest.approx(objective["inf"], rel=1e-6)
    # per observation |r|_inf <= |r|_2 <= |r|_1: the L1-slack objectives are ordered the same way
    assert objective["inf"] < objective["2"] < objective["1"]


def test_outlier_factor(tiny, tmp_path):
    default = clean(tiny, tmp_path)["counts"]["removed_outliers"]
    assert clean(tiny, tmp_path, "--outlier-factor", "0.25")["counts"]["removed_outliers"] == default
    loose = clean(tiny, tmp_path, "--outlier-factor", "20")["counts"]["removed_outliers"]
    assert loose < default


def test_depth_weighted(tiny, tmp_path):
    assert clean(tiny, tmp_path)["estimator_info"]["passes"] == 1
    assert clean(tiny, tmp_path, "--depth-weighted")["estimator_info"]["passes"] == 2


def test_fix_cameras_keeps_every_pose(tiny, tmp_path):
    def centres(path):
        rec = colmap_io.read_reconstruction(path)
        return colmap_io.scene_from_reconstruction(rec).frame_centers()

    c0 = centres(tiny)
    moved = clean(tiny, tmp_path)
    fixed = clean(tiny, tmp_path, "--fix-cameras")
    assert np.abs(centres(moved["_out"]) - c0).max() > 1e-6
    assert np.abs(centres(fixed["_out"]) - c0).max() < 1e-9
    assert fixed["counts"]["removed_outliers"] > 0


def test_min_tri_angle_and_far_points(tiny, tmp_path):
    angles = np.degrees(colmap_io.scene_from_reconstruction(colmap_io.read_reconstruction(tiny))
                        .triangulation_angles())
    cut = float(np.percentile(angles, 20))
    expected = int(np.sum(angles < cut))
    assert clean(tiny, tmp_path)["far_points"]["count"] == 0
    keep = clean(tiny, tmp_path, "--min-tri-angle", cut)
    assert keep["far_points"]["count"] == expected and keep["removed_counts"]["far_point"] == 0
    drop = clean(tiny, tmp_path, "--min-tri-angle", cut, "--far-points", "drop")
    assert drop["removed_counts"]["far_point"] > 0
    assert drop["counts"]["points_after"] <= keep["counts"]["points_after"] - expected


def test_refine_intrinsics(tiny, tmp_path):
    def params(path):
        rec = colmap_io.read_reconstruction(path)
        return np.concatenate([np.asarray(c.params) for _, c in sorted(rec.cameras.items())])

    ref = clean(tiny, tmp_path, "--refine")
    both = clean(tiny, tmp_path, "--refine-intrinsics")  # implies --refine
    assert ref["refine"]["refine_intrinsics"] is False and both["refine"]["refine_intrinsics"] is True
    assert np.array_equal(params(ref["_out"]), params(tiny))
    assert not np.allclose(params(both["_out"]), params(tiny), rtol=0, atol=1e-9)


@pytest.mark.parametrize("m", [5, 12])
def test_num_outliers(tiny, tmp_path, m):
    data = clean(tiny, tmp_path, "--estimator", "kk", "--num-outliers", m)
    assert data["counts"]["removed_outliers"] == m


def test_sh_options(tiny, tmp_path):
    default = clean(tiny, tmp_path, "--estimator", "sh")
    capped = clean(tiny, tmp_path, "--estimator", "sh", "--max-removed", "3")
    assert default["counts"]["removed_outliers"] > 6
    # it stops once more than 3 are gone: the last cycle's support set may take it past 3, not to the default
    assert 3 < capped["counts"]["removed_outliers"] < default["counts"]["removed_outliers"]
    assert capped["estimator_info"]["cycles"] < default["estimator_info"]["cycles"]
    residual = clean(tiny, tmp_path, "--estimator", "sh", "--sh-support", "residual", "--support-tol", "0.5")
    assert removed(residual) != removed(default)
    wide = clean(tiny, tmp_path, "--estimator", "sh", "--sh-support", "residual", "--support-tol", "5")
    assert wide["counts"]["removed_outliers"] > residual["counts"]["removed_outliers"]


def test_linf_method_and_gap(tiny, tmp_path):
    bis = clean(tiny, tmp_path, "--estimator", "linf")["estimator_info"]
    din = clean(tiny, tmp_path, "--estimator", "linf", "--linf-method", "dinkelbach")["estimator_info"]
    assert bis["method"] == "bisection" and din["method"] == "dinkelbach"
    assert bis["gamma_upper_px"] - bis["gamma_lower_px"] < 1e-3
    coarse = clean(tiny, tmp_path, "--estimator", "linf", "--gap", "5")["estimator_info"]
    assert coarse["programs"] < bis["programs"]
    assert coarse["gamma_upper_px"] - coarse["gamma_lower_px"] < 5


def test_irlp_options(tiny, tmp_path):
    ones = clean(tiny, tmp_path, "--estimator", "irlp")["estimator_info"]
    l1 = clean(tiny, tmp_path, "--estimator", "irlp", "--init", "l1")["estimator_info"]
    assert ones["init"] == "ones" and l1["init"] == "l1"
    one = clean(tiny, tmp_path, "--estimator", "irlp", "--ir-iterations", "1")["estimator_info"]
    assert one["iterations"] == 1 < ones["iterations"]
    g = clean(tiny, tmp_path, "--estimator", "irlp", "--ir-gamma", "1")["estimator_info"]
    assert g["surrogate"] != pytest.approx(ones["surrogate"], rel=1e-3)


def test_flag_above_sigma_linf_and_prox(tiny, tmp_path):
    assert clean(tiny, tmp_path, "--estimator", "linf")["counts"]["removed_outliers"] == 0
    assert clean(tiny, tmp_path, "--estimator", "linf", "--flag-above-sigma")["counts"]["removed_outliers"] > 0
    args = ("--estimator", "prox", "--prox-iterations", "30")
    plain = clean(tiny, tmp_path, *args)
    assert plain["counts"]["removed_outliers"] == 0 and plain["estimator_info"]["iterations"] == 30
    flagged = clean(tiny, tmp_path, *args, "--flag-above-sigma")
    assert flagged["counts"]["removed_outliers"] > 0


def test_prox_and_sh_prox_flags(tiny, tmp_path):
    numpy = clean(tiny, tmp_path, "--estimator", "prox", "--prox-iterations", "20", "--x-step", "numpy",
                  "--rho0", "0.01", "--eta", "1.05")["estimator_info"]
    assert numpy["x_step"] == "numpy" and numpy["iterations"] == 20
    args = ("--estimator", "sh-prox", "--prox-iterations", "30", "--cycle-iterations", "20")
    default = clean(tiny, tmp_path, *args)
    capped = clean(tiny, tmp_path, *args, "--max-removed-fraction", "0.05")
    assert capped["counts"]["removed_outliers"] <= 0.05 * 200 < default["counts"]["removed_outliers"]


# ------------------------------------------------------------------ refusal of options the estimator does not use
REFUSED = [
    ("l1", ["--num-outliers", "5"], "--num-outliers", "kk"),
    ("kk", ["--outlier-factor", "0.3"], "--outlier-factor", "l1"),
    ("olsson", ["--outlier-factor", "0.3"], "--outlier-factor", "l1"),
    ("sh", ["--outlier-factor", "0.3"], "--outlier-factor", "l1"),
    ("linf", ["--outlier-factor", "0.3"], "--outlier-factor", "l1"),
    ("linf", ["--depth-weighted"], "--depth-weighted", "dk"),
    ("prox", ["--depth-weighted"], "--depth-weighted", "l1"),
    ("l1", ["--linf-method", "dinkelbach"], "--linf-method", "linf"),
    ("l1", ["--flag-above-sigma"], "--flag-above-sigma", "prox"),
    ("sh-prox", ["--flag-above-sigma"], "--flag-above-sigma", "prox"),
    ("dk", ["--init", "l1"], "--init", "irlp"),
    ("kk", ["--max-removed", "3"], "--max-removed", "sh"),
    ("sh", ["--max-removed-fraction", "0.1"], "--max-removed-fraction", "sh-prox"),
    ("irlp", ["--prox-iterations", "3"], "--prox-iterations", "prox"),
]


@pytest.mark.parametrize("estimator,args,flag,user", REFUSED, ids=[f"{e}{a[0]}" for e, a, _, _ in REFUSED])
def test_option_not_used_by_the_estimator_is_refused(tiny, tmp_path, estimator, args, flag, user):
    out = tmp_path / "out"
    res = run("clean", tiny, "-o", out, "--estimator", estimator, *args)
    lines = [ln for ln in res.output.splitlines() if ln.strip()]
    assert res.exit_code == 1 and len(lines) == 1, res.output
    assert flag in lines[0] and f"estimator {estimator!r}" in lines[0] and user in lines[0], lines[0]
    assert "Traceback" not in res.output and not out.exists()


def test_python_api_refuses_too(tiny):
    rec = colmap_io.read_reconstruction(tiny)
    with pytest.raises(InputError, match="outlier_factor .*estimator 'kk'"):
        cl.clean(rec, cl.CleanOptions(estimator="kk", outlier_factor=0.3))
    with pytest.raises(InputError, match="'num_outliers' does not apply to estimator 'l1'.*kk"):
        cl.clean(rec, cl.CleanOptions(estimator_options={"num_outliers": 3}))
    # the defaults (None) refuse nothing; norm is prox's p
    assert cl.clean(rec, cl.CleanOptions(estimator="kk", sigma=2.0,
                                         decision="estimator")).counts["removed_outliers"] == 0
    from colmap_linf.pipeline.options import estimator_options

    opts = estimator_options(cl.CleanOptions(estimator="prox", norm="2"))
    assert opts.p == "2"
    with pytest.raises(InputError, match="mark_above_sigma .*'sh-prox'"):  # a field sh-prox inherits, unused
        cl.clean(rec, cl.CleanOptions(estimator="sh-prox", estimator_options={"mark_above_sigma": True}))


# ------------------------------------------------------------------ prox / sh-prox on a rig scene
@pytest.mark.parametrize("estimator,extra", [
    ("prox", {"max_iterations": 20, "x_step": "numpy", "mark_above_sigma": True}),
    ("prox", {"max_iterations": 20, "mark_above_sigma": True}),
    ("sh-prox", {"max_iterations": 30, "cycle_iterations": 20}),
], ids=["prox-numpy", "prox-pycolmap", "sh-prox"])
def test_prox_on_rig_scene(estimator, extra):
    scene = make_scene(num_frames=4, num_points=40, cameras_per_rig=2, num_rigs=1, noise_px=0.5,
                       outlier_ratio=0.1, outlier_offset_px=20.0, camera_model="OPENCV", seed=5)
    res = cl.clean(scene.reconstruction, cl.CleanOptions(sigma=2.0, estimator=estimator, estimator_options=extra))
    assert all(c["status"] == "solved" for c in res.components)
    found = pairs(res.removed[res.removed_reason == RemovalReason.OUTLIER])
    truth = pairs(scene.outliers)
    assert len(found & truth) >= 0.5 * len(truth)  # the gross outliers are above sigma after L-inf


# ------------------------------------------------------------------ clean-many and clean-partitioned share them
def test_clean_many_takes_every_clean_option(tiny, tmp_path, serial_dask):
    for k in range(2):
        shutil.copytree(tiny, tmp_path / "in" / f"m{k}" / "sparse")
    out = tmp_path / "many"
    res = run("clean-many", str(tmp_path / "in" / "*" / "sparse"), "-o", out, "--sigma", "2", "--norm", "2",
              "--workers", "0", "--estimator", "kk", "--num-outliers", "7", "--decision", "estimator", "-q")
    assert res.exit_code == 0, res.output
    assert serial_dask["workers"] == 0
    rows = json.loads((out / "summary.json").read_text())
    assert [r["removed_outliers"] for r in rows] == [7, 7]
    res = run("clean-many", str(tmp_path / "in" / "*" / "sparse"), "-o", tmp_path / "many2",
              "--estimator", "l1", "--num-outliers", "7")
    assert res.exit_code == 1 and "--num-outliers does not apply to estimator 'l1'" in res.output
    assert not (tmp_path / "many2").exists()


def test_clean_partitioned_merge_rule_and_final_pass(tiny, tmp_path, serial_dask):
    def part(*args):
        out, report = tmp_path / f"p{len(list(tmp_path.iterdir()))}", tmp_path / "r.json"
        res = run("clean-partitioned", tiny, "-o", out, "--sigma", "2", "--max-frames", "2", "--overlap", "1",
                  "--report", report, "-q", *args)
        assert res.exit_code == 0, res.output
        return json.loads(report.read_text())

    any_, all_ = part("--merge-rule", "any", "--final-pass", "none"), part("--merge-rule", "all", "--final-pass",
                                                                           "none")
    assert any_["estimator_info"]["partition"]["merge_rule"] == "any"
    assert any_["estimator_info"]["partition"]["observations_in_several_clusters"] > 0
    assert removed(all_) < removed(any_)
    lp = part("--final-pass", "lp")
    assert lp["estimator_info"]["final"]["final_pass"] == "lp" and "extra_outliers" in lp["estimator_info"]["final"]
    ba = part()
    assert ba["estimator_info"]["final"]["final_pass"] == "ba"
    shown = run("clean-partitioned", tiny, "-o", tmp_path / "shown", "--max-frames", "2", "--overlap", "1")
    line = next(ln for ln in shown.output.splitlines() if ln.startswith("removed:"))
    # no threshold is recorded for the clusters: the line names the band, with no empty threshold before it
    assert "(LP sigma " in line and ", auto; estimator l1)" in line and "(, " not in line, line
    res = run("clean-partitioned", tiny, "-o", tmp_path / "px", "--estimator", "prox")
    assert res.exit_code == 1 and "partitioned" in res.output and not (tmp_path / "px").exists()


def test_partitioned_refuses_output_inside_input(tiny, tmp_path):
    src = tmp_path / "in"
    shutil.copytree(tiny, src)
    before = tree_checksum(src)
    from colmap_linf.pipeline.partition import clean_partitioned_model

    with pytest.raises(InputError, match="inside the input"):
        clean_partitioned_model(src, src / "clean", cl.CleanOptions(sigma=2.0))
    assert tree_checksum(src) == before and not (src / "clean").exists()


# ------------------------------------------------------------------ the decision stage's options
def test_decision_options(tiny, tmp_path):
    refit = clean(tiny, tmp_path, "--decision", "refit", sigma="auto")
    own = clean(tiny, tmp_path, "--decision", "estimator", sigma="auto")
    assert refit["decision"]["stage"] == "refit" and own["decision"]["stage"] == "estimator"
    assert refit["counts"]["removed_by_stage2_only"] + refit["decision"]["readmitted_by_stage2"] > 0
    assert own["counts"]["removed_by_stage2_only"] == 0
    assert refit["reprojection_error_px"]["after"]["median"] < own["reprojection_error_px"]["after"]["median"]
    est = clean(tiny, tmp_path, "--decision", "refit", "--decision-cameras", "estimate", sigma="auto")
    assert est["decision"]["cameras"] == "estimate" and refit["decision"]["cameras"] in ("input", "estimate")
    # --sigma auto: the 4 px floor, then without it the Gaussian quantile of the noise alone
    assert refit["decision"]["threshold"]["threshold_px_min"] == 4.0
    low = clean(tiny, tmp_path, "--decision", "refit", "--mapper-max-error", "0", "--false-alarm", "0.01",
                sigma="auto")
    noise = low["decision"]["threshold"]["noise_px"]
    assert low["decision"]["threshold"]["threshold_px_max"] == pytest.approx(np.sqrt(-2 * np.log(0.01)) * noise)
    assert low["counts"]["removed_outliers"] >= refit["counts"]["removed_outliers"]


@pytest.mark.parametrize("args,message", [
    (["--estimator", "prox", "--solver", "clarabel"], "--solver does not apply to estimator 'prox'"),
    (["--estimator", "sh-prox", "--time-limit", "5"], "--time-limit does not apply to estimator 'sh-prox'"),
    (["--norm", "2", "--solver", "highs"], "--norm 2 needs second-order cone programs"),
    (["--fix-cameras", "--refine"], "--refine does not apply with --fix-cameras"),
    (["--false-alarm", "0.01"], "--false-alarm applies only to --sigma auto"),
    (["--mapper-max-error", "3"], "--mapper-max-error applies only to --sigma auto"),
    (["--decision", "estimator", "--decision-cameras", "input"], "--decision-cameras applies only to --decision refit"),
])
def test_decision_options_refused_where_they_do_not_apply(tiny, tmp_path, args, message):
    out = tmp_path / "refused"
    res = run("clean", tiny, "-o", out, "--sigma", "2", *args)
    assert res.exit_code != 0 and message in res.output
    assert not out.exists()


def test_partitioned_refuses_the_refit_stage(tiny, tmp_path, serial_dask):
    out = tmp_path / "part"
    res = run("clean-partitioned", tiny, "-o", out, "--decision", "refit")  # not offered there
    assert res.exit_code == 2 and "No such option '--decision'" in res.output and not out.exists()
    from colmap_linf.pipeline.partition import clean_partitioned

    with pytest.raises(InputError, match="--decision refit does not apply to partitioned cleaning"):
        clean_partitioned(colmap_io.read_reconstruction(tiny), cl.CleanOptions(decision="refit"))


def test_partitioned_takes_the_threshold_options_as_clean_does(tiny):
    # the threshold step is shared: --false-alarm, --mapper-max-error and --outlier-factor reach clean-partitioned
    from colmap_linf.pipeline.partition import PartitionOptions, clean_partitioned

    rec = colmap_io.read_reconstruction(tiny)
    popts = PartitionOptions(max_frames=3, final_pass="none")
    base = cl.CleanOptions(decision="estimator")
    other = cl.CleanOptions(decision="estimator", false_alarm=1e-2, mapper_max_error=0.0, outlier_factor=0.5)
    for opts in (base, other):
        part = clean_partitioned(rec, opts, popts)
        assert part.sigma_px == pytest.approx(cl.clean(rec, opts).sigma_px, rel=1e-12)
    assert clean_partitioned(rec, other, popts).sigma_px != clean_partitioned(rec, base, popts).sigma_px
