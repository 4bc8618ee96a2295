"""Every estimator through ``clean(..., CleanOptions(estimator=NAME))`` on synthetic scenes with ground truth."""

import numpy as np
import pytest
from est_helpers import centers, normalized_center_error, pairs

import colmap_linf as cl
from colmap_linf import RemovalReason, estimators
from colmap_linf.datasets.synthetic import make_scene

SIGMA_PX = 2.0


@pytest.fixture(scope="module")
def scene():
    """8 frames, 120 points (~960 observations), 0.5 px noise, 10% outliers >= 20 px per coordinate."""
    return make_scene(num_frames=8, num_points=120, noise_px=0.5, outlier_ratio=0.1, outlier_offset_px=20.0, seed=3)


@pytest.fixture(scope="module")
def run(scene):
    cache = {}

    def get(name, **kw):
        key = (name, tuple(sorted(kw.items())))
        if key not in cache:
            fix = kw.pop("fix_cameras", False)
            norm = kw.pop("norm", "inf")
            # the estimator's own rule: these tests are about the estimators (the refit stage: tests/test_decision.py)
            opts = cl.CleanOptions(sigma=SIGMA_PX, estimator=name, estimator_options=kw, fix_cameras=fix, norm=norm,
                                   decision="estimator")
            cache[key] = cl.clean(scene.reconstruction, opts)
        return cache[key]

    return get


def detection(scene, res):
    truth = pairs(scene.outliers)
    found = pairs(res.removed[res.removed_reason == RemovalReason.OUTLIER])
    genuine = res.counts["observations_before"] - len(truth)
    return len(truth & found) / len(truth), len(found - truth) / genuine


# (estimator, extra options, min recall, max false-positive rate among genuine observations, max centre error)
CASES = [
    ("l1", {}, 0.95, 0.05, 0.05),
    ("dk", {}, 0.95, 0.05, 0.05),
    ("dk", {"method": "dinkelbach", "depth_weighted": True}, 0.95, 0.05, 0.05),
    ("irlp", {}, 0.95, 0.02, 0.05),
    ("irlp", {"init": "linf"}, 0.95, 0.02, 0.05),
    ("irqp", {}, 0.95, 0.02, 0.05),
    ("olsson", {}, 0.95, 0.05, 0.05),
    ("kk", {"num_outliers": 96}, 0.9, 0.05, 0.05),
    # Sim-Hartley: the exact counts the README states are in test_sh_false_positives_as_in_the_readme
    ("sh", {}, 0.95, 0.011, 0.05),  # 9 of 864 genuine
    # 191-574 of 864 seen (the BLAS kernels decide which): whole near-max sets go
    ("sh", {"support": "residual"}, 0.95, 0.75, 0.05),
]


@pytest.mark.parametrize("name,extra,recall_min,fp_max,err_max", CASES,
                         ids=[f"{c[0]}-{'-'.join(map(str, c[1].values())) or 'default'}" for c in CASES])
def test_outlier_detection_and_camera_accuracy(scene, run, name, extra, recall_min, fp_max, err_max):
    assert len(scene.outliers) == 96
    res = run(name, **extra)
    recall, fp = detection(scene, res)
    assert recall >= recall_min
    assert fp <= fp_max
    err = normalized_center_error(centers(res.reconstruction), centers(scene.truth))
    assert err <= err_max
    assert res.after.max < res.before.max


def test_kk_removes_at_most_the_presumed_number(run):
    for m in (50, 96):
        res = run("kk", num_outliers=m)
        assert res.counts["removed_outliers"] <= m
        assert res.components[0]["gamma"] > 0


def test_sh_false_positives_as_in_the_readme(scene, run):
    """README, Known limits: on this scene the L1-slack support set (default) removes 9 genuine observations
    (recall 0.98) in 95 cycles, the literal residual rule far more (recall 1.0) in a few cycles. How many is
    chaotic: which errors lie within 0.01 px of the max depends on the last bits of the L-inf solution, so on
    the solver's path and on the BLAS kernels. Seen: 191 in 9 cycles with Clarabel's level programs (before
    session 10); 361 in 6 on fast with OpenBLAS's Haswell kernels (AMD Zen 2, or OPENBLAS_CORETYPE=Haswell);
    574 in 5 with its AVX-512 kernels (AMD Zen 4). The default's 9 in 95 cycles was the same in all three."""
    truth = pairs(scene.outliers)
    slack, literal = run("sh"), run("sh", support="residual")
    flagged = {k: pairs(r.removed[r.removed_reason == RemovalReason.OUTLIER]) for k, r in (("slack", slack),
                                                                                         ("literal", literal))}
    fp = {k: len(f - truth) for k, f in flagged.items()}
    tp = {k: len(f & truth) for k, f in flagged.items()}
    assert fp["slack"] <= 9 and fp["literal"] >= 150, fp  # the literal rule: at least 16x the default's
    assert tp["slack"] >= 94 and tp["literal"] >= 96, tp  # 0.98 and 1.0 of 96
    assert slack.components[0]["cycles"] == 95 and literal.components[0]["cycles"] <= 10


def test_sh_stops_below_sigma_or_at_max_removed(run):
    res = run("sh")
    assert res.components[0]["cycles"] >= 2
    assert res.components[0]["gamma_upper"] <= SIGMA_PX
    capped = run("sh", max_removed=40)
    removed = capped.counts["removed_outliers"]
    assert 40 < removed < res.counts["removed_outliers"]


def test_olsson_leaves_no_positive_slack(run):
    res = run("olsson")
    assert res.components[0]["cycles"] >= 2
    # no remaining observation is above sigma (approximate pixel errors of the full camera model)
    assert res.after.max <= SIGMA_PX * 1.05


def test_linf_alone_is_pulled_by_outliers(scene, run):
    """linf removes nothing by default, certifies its bracket in pixels, and is much worse than dk here."""
    res = run("linf")
    comp = res.components[0]
    assert res.counts["removed_outliers"] == 0
    assert 0 <= comp["gamma_upper_px"] - comp["gamma_lower_px"] <= 1e-3
    assert comp["gamma_lower_px"] > 10.0  # the outliers are >= 20 px off: no placement fits all of them
    err_linf = normalized_center_error(centers(res.reconstruction), centers(scene.truth))
    err_dk = normalized_center_error(centers(run("dk").reconstruction), centers(scene.truth))
    assert err_dk < err_linf


def test_linf_on_clean_data_is_accurate():
    s = make_scene(num_frames=6, num_points=80, noise_px=0.5, outlier_ratio=0.0, seed=7)
    for method in ("bisection", "dinkelbach"):
        res = cl.clean(s.reconstruction, cl.CleanOptions(sigma=2.0, estimator="linf",
                                                         estimator_options={"method": method}))
        comp = res.components[0]
        assert comp["gamma_upper_px"] < 2.5
        assert normalized_center_error(centers(res.reconstruction), centers(s.truth)) < 0.02


@pytest.mark.parametrize("name", ["l1", "dk", "olsson"])
def test_norm_2_socp(scene, run, name):
    res = run(name, norm="2")
    recall, fp = detection(scene, res)
    assert recall >= 0.95 and fp <= 0.05


@pytest.mark.parametrize("name", ["l1", "irlp", "dk"])
def test_fix_cameras_keeps_every_pose_and_cleans_points(scene, run, name):
    res = run(name, fix_cameras=True)
    rec_in, rec_out = scene.reconstruction, res.reconstruction
    for i in rec_in.reg_image_ids():
        a = rec_in.images[i].cam_from_world().matrix()
        b = rec_out.images[i].cam_from_world().matrix()
        assert np.array_equal(a, b)
    recall, fp = detection(scene, res)
    assert recall >= 0.95 and fp <= 0.05
    assert res.components[0]["scale"] == 1.0


@pytest.mark.parametrize("name, kw, limit", [("kk", {"num_outliers": 96}, 96), ("sh", {"max_removed": 60}, 60)])
def test_fix_cameras_counts_over_the_whole_model(scene, name, kw, limit):
    """kk's num_outliers and sh's max_removed count over the whole model: with every pose fixed and the points in
    groups of 30 (Dask's tasks) and chunks (fast's), each group had got the whole count (kk: 4 x 96)."""
    res = cl.clean(scene.reconstruction, cl.CleanOptions(sigma=SIGMA_PX, estimator=name, estimator_options=kw,
                                                         fix_cameras=True, decision="estimator", points_per_task=30))
    stage1 = int(np.sum(res.removed_reason == RemovalReason.OUTLIER))
    if name == "kk":
        assert stage1 <= limit and detection(scene, res)[0] >= 0.9  # (CASES: kk 0.9)
    else:  # sh stops once more than max_removed are gone (61 here, as with free cameras; 112 without the limit)
        assert limit < stage1 <= limit + 8


def test_every_registered_estimator_is_reachable_and_unknown_options_fail(scene):
    assert {"l1", "linf", "dk", "irlp", "irqp", "sh", "kk", "olsson"} <= set(estimators.names())
    with pytest.raises(cl.InputError):
        cl.clean(scene.reconstruction, cl.CleanOptions(sigma=2.0, estimator="kk", estimator_options={"bogus": 1}))
