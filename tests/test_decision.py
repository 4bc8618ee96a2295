"""The decision stage (colmap_linf.pipeline.decision): threshold rule, studentized test, detection with known truth."""

from __future__ import annotations

import numpy as np
import pycolmap
import pytest

import colmap_linf as cl
from colmap_linf.benchmarks import baselines
from colmap_linf.benchmarks.detection import camera_shift, inject, obs_keys, pair_keys, scene_radius
from colmap_linf.colmap_io import image_centers_by_id, read_reconstruction, scene_from_reconstruction
from colmap_linf.datasets.synthetic import make_scene
from colmap_linf.pipeline import decision

from conftest import model_path


# ---------------------------------------------------------------- the threshold rule
def _noisy_residuals(sigmas, n_per_camera, contamination=0.05, seed=0):
    rng = np.random.default_rng(seed)
    r, cam, bad = [], [], []
    for c, s in enumerate(sigmas):
        rc = rng.normal(scale=s, size=(n_per_camera, 2))
        b = rng.random(n_per_camera) < contamination
        rc[b] += rng.choice([-1, 1], size=(b.sum(), 2)) * rng.uniform(10, 30, size=(b.sum(), 2))
        r.append(rc)
        cam.append(np.full(n_per_camera, c + 1))
        bad.append(b)
    return np.concatenate(r), np.concatenate(cam), np.concatenate(bad)


def test_threshold_follows_the_noise_of_each_camera():
    # two cameras, 1.5 and 3 px noise (the Gaussian part is above the 4 px mapper floor), 5% gross errors
    r, cam, bad = _noisy_residuals([1.5, 3.0], 100_000)
    o = decision.DecisionOptions(false_alarm=1e-3)
    thr = decision.calibrated_threshold(r, cam, o)
    k = np.sqrt(-2 * np.log(1e-3))  # chi2 with 2 dof: the quantile in closed form
    for c, s in ((1, 1.5), (2, 3.0)):
        # the MAD of a 5%-contaminated sample overestimates sigma by a few percent, never by 10%
        assert thr.noise_px_per_camera[c] == pytest.approx(s, rel=0.08)
        assert np.allclose(thr.tau_px[cam == c], k * thr.noise_px_per_camera[c])
    # the false-alarm level holds on the genuine residuals (binomial: 200k x 1e-3 = 200 expected)
    alarms = np.linalg.norm(r[~bad], axis=1) > thr.tau_px[~bad]
    assert alarms.sum() <= 3 * 1e-3 * (~bad).sum()
    assert (np.linalg.norm(r[bad], axis=1) > thr.tau_px[bad]).mean() > 0.99


def test_threshold_never_below_the_mapper_bound_and_pools_small_cameras():
    r, cam, _ = _noisy_residuals([0.5, 0.5], 150)  # 150 observations: below min_camera_observations
    thr = decision.calibrated_threshold(r, cam, decision.DecisionOptions())
    assert np.all(thr.tau_px == 4.0)
    assert set(thr.noise_px_per_camera.values()) == {thr.noise_px}
    thr0 = decision.calibrated_threshold(r, cam, decision.DecisionOptions(mapper_max_error_px=0.0))
    assert np.allclose(thr0.tau_px, np.sqrt(-2 * np.log(1e-4)) * thr.noise_px)


# ---------------------------------------------------------------- the studentized test
@pytest.fixture(scope="module")
def small():
    sc = make_scene(num_frames=8, num_points=200, noise_px=0.5, outlier_ratio=0.0, seed=11)
    return scene_from_reconstruction(sc.reconstruction)


def test_studentized_residual_is_the_same_inside_and_outside_the_fit(small):
    # the statistic of an observation must not depend on which side of the set it is on
    inl = np.ones(small.num_observations, bool)
    X = decision.triangulate(small, small.frame_translations, small.points, inl.astype(float), steps=5)
    stat_in, size_in = decision.studentized(small, small.frame_translations, X, inl)
    rng = np.random.default_rng(0)
    probe = rng.choice(small.num_observations, size=40, replace=False)
    probe = probe[np.unique(small.obs_point[probe], return_index=True)[1]]  # one observation per point at most
    out = inl.copy()
    out[probe] = False
    X_out = decision.triangulate(small, small.frame_translations, X, out.astype(float), steps=5)
    stat_out, size_out = decision.studentized(small, small.frame_translations, X_out, out)
    assert np.allclose(stat_out[probe], stat_in[probe], rtol=0.02, atol=1e-3)
    assert np.allclose(size_out[probe], size_in[probe], rtol=0.02, atol=1e-3)


def test_studentized_residual_sees_what_the_fit_absorbed(small):
    # a 6 px error on a long track: the plain residual shrinks, the studentized one does not
    inl = np.ones(small.num_observations, bool)
    uv = small.obs_uv.copy()
    p = 0
    small2 = type(small)(**{**small.__dict__, "obs_uv": uv})
    small2.obs_uv[p] += np.array([6.0, 0.0]) * small.obs_norm_per_px[p]
    X = decision.triangulate(small2, small2.frame_translations, small2.points, inl.astype(float), steps=5)
    stat, size = decision.studentized(small2, small2.frame_translations, X, inl)
    assert size[p] < 5.9  # the fit moved the point towards the corrupted observation
    assert stat[p] > 5.9  # the studentized residual restores it


# ---------------------------------------------------------------- detection with known truth
@pytest.fixture(scope="module")
def truth_model():
    """A model as a mapper would ship it: 0.5 px noise, every observation in the fit (no injected errors)."""
    return make_scene(num_frames=10, num_points=400, noise_px=0.5, outlier_ratio=0.0, seed=21).reconstruction


def _score(rec0, rec, bad, removed):
    s0 = scene_from_reconstruction(rec0)
    flagged = np.isin(obs_keys(s0), pair_keys(removed))
    return np.sum(flagged & bad) / bad.sum(), np.sum(~flagged & ~bad) / np.sum(~bad)


@pytest.mark.parametrize("protocol", ["P1", "P2"])
@pytest.mark.parametrize("a", [3.0, 5.0, 20.0])
def test_default_clean_finds_small_errors(truth_model, protocol, a):
    s0 = scene_from_reconstruction(truth_model)
    rec, bad, _ = inject(truth_model, s0, a, 0.05, seed=1)
    if protocol == "P2":
        baselines.default_bundle_adjustment(rec)
    res = cl.clean(rec)  # no options: the defaults are the product
    recall, kept = _score(truth_model, rec, bad, res.removed)
    filt = baselines.colmap_filter(rec)
    recall_f, kept_f = _score(truth_model, rec, bad, filt.removed)
    # measured (seed 1): a = 5, 20: recall 1.0, kept 1.0 (COLMAP's filter at a = 20: kept 0.87);
    # a = 3 (errors of 4.2 px and up, just above the 4 px floor): 0.80 / 0.79 against the filter's 0.81
    assert recall >= (0.99 if a >= 5 else 0.75)
    assert kept >= 0.995
    assert recall >= recall_f - 0.03 and kept >= kept_f
    # the cameras stay where they were (the default keeps the better-fitting camera set)
    radius = scene_radius(np.array(list(image_centers_by_id(truth_model).values())))
    assert camera_shift(res.reconstruction, image_centers_by_id(truth_model), radius)[1] < 0.01


def test_estimator_decision_is_the_old_rule_and_finds_less(truth_model):
    s0 = scene_from_reconstruction(truth_model)
    rec, bad, _ = inject(truth_model, s0, 5.0, 0.05, seed=2)
    refit = cl.clean(rec)
    own = cl.clean(rec, cl.CleanOptions(decision="estimator"))
    r_refit, k_refit = _score(truth_model, rec, bad, refit.removed)
    r_own, k_own = _score(truth_model, rec, bad, own.removed)
    assert own.counts["removed_by_stage2_only"] == 0 and "cameras" not in own.decision
    assert r_refit > r_own
    # the kept observations fit the output at least as well as the input (the LP alone spreads them)
    assert refit.after.median <= refit.before.median + 1e-9
    assert own.after.median > refit.after.median


def test_uncorrupted_model_keeps_everything_in_place(truth_model):
    res = cl.clean(truth_model)
    assert res.counts["removed_outliers"] <= 0.005 * res.counts["observations_before"]
    radius = scene_radius(np.array(list(image_centers_by_id(truth_model).values())))
    assert camera_shift(res.reconstruction, image_centers_by_id(truth_model), radius)[1] < 0.01


@pytest.mark.parametrize("cameras", ["input", "estimate"])
def test_decision_cameras_option(truth_model, cameras):
    s0 = scene_from_reconstruction(truth_model)
    rec, bad, _ = inject(truth_model, s0, 5.0, 0.05, seed=3)
    res = cl.clean(rec, cl.CleanOptions(decision_cameras=cameras))
    assert res.decision["cameras"] == cameras
    recall, kept = _score(truth_model, rec, bad, res.removed)
    assert recall >= 0.9 and kept >= 0.99
    # either camera set ends where the input's cameras are (the estimate is aligned to them)
    radius = scene_radius(np.array(list(image_centers_by_id(truth_model).values())))
    assert camera_shift(res.reconstruction, image_centers_by_id(truth_model), radius)[1] < 0.01


def test_bad_decision_options_are_refused(truth_model):
    for kw in ({"decision": "vote"}, {"decision_cameras": "best"}, {"false_alarm": 0.0}, {"false_alarm": 1.5},
               {"mapper_max_error": -1.0}, {"decision": "estimator", "decision_cameras": "input"},
               {"sigma": 2.0, "false_alarm": 1e-3}, {"sigma": 2.0, "mapper_max_error": 3.0},
               {"fix_cameras": True, "refine": True}):
        with pytest.raises(cl.InputError):
            cl.clean(truth_model, cl.CleanOptions(**kw))


def test_real_model_defaults_detect_and_keep():
    path = model_path("drone_indoor_tello")
    rec0 = read_reconstruction(path)
    s0 = scene_from_reconstruction(rec0)
    rec, bad, _ = inject(rec0, s0, 5.0, 0.05, seed=0)
    res = cl.clean(rec)
    recall, kept = _score(rec0, rec, bad, res.removed)
    filt = baselines.colmap_filter(rec)
    recall_f, kept_f = _score(rec0, rec, bad, filt.removed)
    # measured: recall 0.973, kept 0.997; COLMAP's filter on the same input: 0.954 / 0.986
    assert recall >= 0.95 and kept >= 0.99
    assert recall >= recall_f and kept >= kept_f
    clean0 = cl.clean(rec0)
    assert clean0.counts["removed_outliers"] <= 0.005 * clean0.counts["observations_before"]


def test_refine_keeps_the_input_frame_on_a_real_single_camera_model():
    rec0 = read_reconstruction(model_path("drone_indoor_tello"))
    res = cl.clean(rec0, cl.CleanOptions(refine=True))
    ref = image_centers_by_id(rec0)
    now = image_centers_by_id(res.reconstruction)
    radius = scene_radius(np.array(list(ref.values())))
    shift = np.array([np.linalg.norm(now[i] - ref[i]) for i in ref]) / radius
    assert shift.max() < 0.01  # was 5.3 radii (median) before the alignment back


def test_refine_keeps_the_input_frame_on_a_rig(rig_scene):
    truth = pycolmap.Reconstruction(rig_scene.truth)
    res = cl.clean(truth, cl.CleanOptions(refine=True))
    assert res.refine["camera_centre_shift_relative"] < 0.01  # the refine step's own frame check
    ref = image_centers_by_id(truth)
    now = image_centers_by_id(res.reconstruction)
    radius = scene_radius(np.array(list(ref.values())))
    shift = np.array([np.linalg.norm(now[i] - ref[i]) for i in ref]) / radius
    assert shift.max() < 0.01


@pytest.mark.parametrize("estimator,extra", [("l1", {}), ("irlp", {}), ("olsson", {}), ("dk", {}),
                                             ("kk", {"num_outliers": 30}), ("linf", {})])
def test_every_estimator_can_use_the_refit_stage(estimator, extra):
    # linf removes nothing by itself and kk only its presumed number: the refit stage decides for all
    truth = make_scene(num_frames=6, num_points=120, noise_px=0.5, outlier_ratio=0.0, seed=31).reconstruction
    s0 = scene_from_reconstruction(truth)
    rec, bad, _ = inject(truth, s0, 5.0, 0.05, seed=4)
    res = cl.clean(rec, cl.CleanOptions(estimator=estimator, estimator_options=extra))
    recall, kept = _score(truth, rec, bad, res.removed)
    assert res.decision["stage"] == "refit"
    assert recall >= 0.95 and kept >= 0.99, (recall, kept)


def test_align_back_undoes_a_similarity():
    from colmap_linf.colmap_io.bundle_adjustment import align_back

    rec = make_scene(num_frames=6, num_points=60, noise_px=0.5, outlier_ratio=0.0, seed=41).reconstruction
    ref = image_centers_by_id(rec)
    moved = pycolmap.Reconstruction(rec)
    R = pycolmap.Rotation3d(np.array([0.1, -0.2, 0.3, 0.927]) / np.linalg.norm([0.1, -0.2, 0.3, 0.927]))
    moved.transform(pycolmap.Sim3d(3.7, R, np.array([5.0, -2.0, 1.0])))
    info = align_back(moved, ref)
    assert info["aligned"] and info["scale"] == pytest.approx(1 / 3.7, rel=1e-9)
    now = image_centers_by_id(moved)
    assert max(np.linalg.norm(now[i] - ref[i]) for i in ref) < 1e-9


def test_auto_cameras_take_the_set_the_inliers_fit(small):
    # the input's translations of two frames pulled off: the estimate's (here the truth) has the consensus
    inl = np.ones(small.num_observations, bool)
    tau = np.full(small.num_observations, 4.0)
    pulled = small.frame_translations.copy()
    pulled[[2, 5]] += np.array([0.05, -0.03, 0.0])
    name, quality = decision.choose_cameras(small, {"input": (pulled, small.points),
                                                    "estimate": (small.frame_translations, small.points)},
                                            inl, tau)
    assert name == "estimate" and quality["estimate"]["consensus"] > quality["input"]["consensus"]
    name, _ = decision.choose_cameras(small, {"input": (small.frame_translations, small.points),
                                              "estimate": (pulled, small.points)}, inl, tau)
    assert name == "input"


def test_auto_cameras_keep_the_input_when_the_camera_sets_are_one(small):
    # --fix-cameras: both candidates hold the input's poses, so only their points differ; the input's are taken
    # without a comparison (a median smaller in the last digits, or an L-inf estimate's points, had picked
    # "estimate": prox --fix-cameras then removed 152 of 480 observations for 29 injected errors, sh-prox 53)
    inl = np.ones(small.num_observations, bool)
    tau = np.full(small.num_observations, 4.0)
    for eps in (1e-9, -1e-9, 1e-7, -1e-3):
        nudged = small.points * (1.0 + eps)
        name, quality = decision.choose_cameras(small, {"input": (small.frame_translations, small.points),
                                                        "estimate": (small.frame_translations.copy(), nudged)},
                                                inl, tau)
        assert name == "input" and quality == {}  # no comparison
    # with camera sets that differ, the smaller median still decides (every observation within a 1e6 px tau)
    wide = np.full(small.num_observations, 1e6)
    pulled = small.frame_translations.copy()
    pulled[[2, 5]] += np.array([0.02, -0.01, 0.0])
    name, quality = decision.choose_cameras(small, {"input": (pulled, small.points),
                                                    "estimate": (small.frame_translations, small.points)}, inl, wide)
    assert quality["input"]["consensus"] == quality["estimate"]["consensus"]
    assert name == "estimate" and quality["estimate"]["median_px"] < quality["input"]["median_px"]


def test_refit_removes_an_absorbed_error_only_with_the_studentized_test():
    sc = make_scene(num_frames=8, num_points=50, noise_px=0.0, outlier_ratio=0.0, seed=43, track_length=4)
    s = scene_from_reconstruction(sc.reconstruction)
    p = 0  # a 5 px error on a track of 4: residual 3.30 px in the fit, studentized 4.05 px (measured)
    s.obs_uv[p] += np.array([5.0, 0.0]) * s.obs_norm_per_px[p]
    start = np.ones(s.num_observations, bool)
    tau = np.full(s.num_observations, 3.4)  # 3.30 <= tau, 4.05 > 1.15 tau
    with_test = decision.refit_decide(s, s.frame_translations, s.points, start, tau)
    plain = decision.refit_decide(s, s.frame_translations, s.points, start, tau,
                                  decision.DecisionOptions(studentized_factor=np.inf))
    assert not with_test.inliers[p] and with_test.inliers.sum() == s.num_observations - 1
    assert plain.inliers[p] and plain.inliers.all()


# ---------------------------------------------------------------- start set, recalibration, far points
def test_a_point_stage_1_got_wrong_starts_from_the_larger_consensus():
    # tracks of 3 with the first observation 20 px off; stage 1 "kept" it and dropped a genuine one instead.
    # Under the input geometry only one kept observation is near: the point counts as pulled, and its start
    # must be the larger consensus (the two genuine observations), not stage 1's inconsistent pair
    from colmap_linf.pipeline.decision import refit_stage

    sc = make_scene(num_frames=10, num_points=300, noise_px=0.5, outlier_ratio=0.0, seed=5, track_length=3)
    s = scene_from_reconstruction(sc.reconstruction)
    by_point = np.argsort(s.obs_point, kind="stable").reshape(s.num_points, 3)  # every track has 3
    first, second = by_point[:, 0], by_point[:, 1]
    bad = np.zeros(s.num_observations, bool)
    bad[first] = True
    s.obs_uv[first] += np.array([20.0, -20.0]) * s.obs_norm_per_px[first, None]
    stage1 = np.zeros(s.num_observations, bool)
    stage1[second] = True  # a genuine observation of the same point
    tau = np.full(s.num_observations, 4.0)
    refit = refit_stage(s, np.ones(s.num_observations, bool), stage1, s.frame_translations, s.points, tau,
                        cameras="input")
    out = refit.outlier
    assert np.sum(out & bad) / bad.sum() >= 0.99  # measured 1.0
    assert np.sum(~out & ~bad) / np.sum(~bad) >= 0.99  # measured 1.0; stage 1's start set keeps none


def test_recalibration_lowers_a_threshold_that_a_bundle_adjustment_inflated():
    # 1.5 px noise (the Gaussian quantile is above the 4 px floor), 10% errors of 5 px and up, then one BA:
    # the input's residuals hold the absorbed errors, so its noise estimate is too high
    from colmap_linf.pipeline.decision import refit_stage
    from colmap_linf.pipeline.threshold import choose_threshold

    rec0 = make_scene(num_frames=10, num_points=300, noise_px=1.5, outlier_ratio=0.0, seed=8,
                      track_length=4).reconstruction
    s0 = scene_from_reconstruction(rec0)
    rec, bad, _ = inject(rec0, s0, 5.0, 0.10, seed=2)
    baselines.default_bundle_adjustment(rec)
    s = scene_from_reconstruction(rec)
    thr = choose_threshold(s, "auto").rule
    everything = np.ones(s.num_observations, bool)
    none = np.zeros(s.num_observations, bool)
    args = (s, everything, none, s.frame_translations, s.points, thr.tau_px, "input")
    plain = refit_stage(*args).outlier
    refit = refit_stage(*args, recalibrate=decision.DecisionOptions())
    out, tau2, info = refit.outlier, refit.tau_px, refit.info
    rec_info = info["recalibrated"]
    assert rec_info["lowered"] > 0 and np.all(tau2 <= thr.tau_px) and tau2.max() < thr.tau_px.max()
    assert rec_info["noise_px"] < thr.noise_px
    recall = lambda o: np.sum(o & bad) / bad.sum()  # noqa: E731
    kept = lambda o: np.sum(~o & ~bad) / np.sum(~bad)  # noqa: E731
    assert recall(out) > recall(plain)
    assert kept(out) >= 0.99


def test_far_point_observations_are_tested_and_the_point_stays():
    # a point far away (no parallax) whose observations fit it, one of them then moved by 20 px
    from harden_helpers import reproject

    syn = make_scene(num_frames=8, num_points=200, noise_px=0.5, outlier_ratio=0.0, seed=6)
    rec = syn.reconstruction
    C = np.mean([rec.frames[f].rig_from_world.inverse().translation for f in rec.reg_frame_ids()], axis=0)
    # the point nearest the mean viewing direction: in front of every camera, well inside the images
    ids = sorted(rec.point3D_ids())
    d = np.array([rec.points3D[p].xyz - C for p in ids])
    look = np.mean([rec.frames[f].rig_from_world.rotation.matrix()[2] for f in rec.reg_frame_ids()], axis=0)
    far_id = ids[int(np.argmax(d @ look / np.linalg.norm(d, axis=1)))]
    rec.points3D[far_id].xyz = C + 1e4 * (rec.points3D[far_id].xyz - C)
    reproject(rec, noise_px=0.5, seed=2)
    el = rec.points3D[far_id].track.elements[3]
    rec.images[el.image_id].points2D[el.point2D_idx].xy += np.array([20.0, 20.0])
    res = cl.clean(rec)
    assert far_id in res.far_point_ids.tolist()
    assert res.decision["far_point_outliers"] == 1
    removed = {(int(i), int(p)) for i, p in res.removed[:, :2]}
    assert (el.image_id, el.point2D_idx) in removed
    out = res.reconstruction.points3D[far_id]
    assert out.track.length() == rec.points3D[far_id].track.length() - 1
    np.testing.assert_array_equal(out.xyz, rec.points3D[far_id].xyz)
    before = cl.clean(rec, cl.CleanOptions(decision="estimator"))  # the estimator's rule leaves it as it was
    assert (el.image_id, el.point2D_idx) not in {(int(i), int(p)) for i, p in before.removed[:, :2]}


def test_threshold_per_camera_medians_do_not_depend_on_the_order():
    """The per-camera noise is the median of |r| over the camera's rows, however they are grouped."""
    rng = np.random.default_rng(7)
    cams = rng.choice([3, 11, 5, 8], size=5000, p=[0.5, 0.3, 0.15, 0.05])
    r = rng.normal(size=(5000, 2)) * np.where(cams == 11, 2.0, 0.7)[:, None]
    valid = rng.random(5000) > 0.1
    thr = decision.calibrated_threshold(r, cams, decision.DecisionOptions(min_camera_observations=300), valid)
    for c, noise in thr.noise_px_per_camera.items():
        sel = valid & (cams == c)
        if sel.sum() >= 300:
            assert noise == 1.4826 * float(np.median(np.sort(np.abs(r[sel]).ravel())))
        else:
            assert noise == thr.noise_px
    perm = rng.permutation(5000)  # the same observations in another order: the same figures, bit for bit
    again = decision.calibrated_threshold(r[perm], cams[perm], decision.DecisionOptions(min_camera_observations=300),
                                          valid[perm])
    assert again.noise_px_per_camera == thr.noise_px_per_camera and again.noise_px == thr.noise_px
    assert np.array_equal(again.tau_px, thr.tau_px[perm]) and again.rule == thr.rule


@pytest.mark.parametrize("kernels", ["c", "numba"])
def test_triangulation_kernel_gives_the_numpy_bits(kernels, monkeypatch):
    """The kernel pass of ``triangulate`` (compiled, and numba's) and its numpy path: the same points bit for bit,
    on a real model with zero weights, points pushed behind their cameras (weight 0 there) and points with fewer
    than two rays."""
    pytest.importorskip("numba" if kernels == "numba" else "colmap_linf._ckernels")
    from colmap_linf.solvers import fast_ipm

    monkeypatch.setattr(fast_ipm, "KERNELS", kernels)
    sc = scene_from_reconstruction(read_reconstruction(model_path("kinect_indoor_handheld")))
    rng = np.random.default_rng(3)
    X = sc.points + rng.normal(scale=0.05, size=sc.points.shape)
    X[:50] = -5.0 * X[:50]  # some behind their cameras
    w = (rng.random(sc.num_observations) > 0.2) * rng.uniform(0.5, 2.0, sc.num_observations)  # not only 0 and 1
    w[np.isin(sc.obs_point, np.arange(50, 80))] = 0.0  # no rays at all
    T = sc.frame_translations + rng.normal(scale=0.01, size=sc.frame_translations.shape)
    assert decision._kernels().__name__.endswith("_ckernels" if kernels == "c" else "_decision_kernels")
    with_kernel = decision.triangulate(sc, T, X, w, steps=3)
    monkeypatch.setattr(decision, "_kernels", lambda: None)
    numpy_path = decision.triangulate(sc, T, X, w, steps=3)
    assert np.array_equal(with_kernel, numpy_path)
    assert not np.array_equal(with_kernel, X)
    assert np.array_equal(with_kernel[50:80], X[50:80])  # singular normal matrices: the points stay
