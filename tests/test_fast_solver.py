"""The structure-exploiting interior point (``fast``) against Clarabel on the same LPs."""

from __future__ import annotations

import logging
from pathlib import Path

import numpy as np
import pytest

from colmap_linf.colmap_io import read_reconstruction, scene_from_reconstruction
from colmap_linf.datasets.synthetic import make_scene
from colmap_linf.estimators.l1_slack import minimal_slack, outlier_mask
from colmap_linf.pipeline.clean import clean
from colmap_linf.pipeline.options import CleanOptions
from colmap_linf.problem import LinearProgram, build_residual_model, build_slack_lp
from colmap_linf.scene import connected_components, subset
from colmap_linf.solvers import SolverOptions, SolverStatus, get_backend

# both solvers stop at a relative gap of 1e-8; their objectives on these problems differ by at most 2.1e-8
# (measured), so 1e-7 relative is what the README claims
REL_TOL = 1e-7
TIE = 1e-3  # relative band around the outlier threshold where solver precision decides


def _data_dir() -> Path | None:
    for d in (Path(__file__).resolve().parents[1] / ".." / "shared" / "data", Path("/work/shared/data")):
        if d.exists():
            return d
    return None


def _model_like_clean(scene, fixed_all=False, rig_scale=False):
    """The residual model of the largest component, gauge as in clean(): busiest frame fixed at the origin
    (``rig_scale``: the sensor offsets times the scale column lambda, as clean() builds a rig's model)."""
    n, labels = connected_components(scene)
    sizes = np.bincount(labels[scene.obs_frame], minlength=n)
    part = subset(scene, labels[scene.obs_frame] == int(np.argmax(sizes)))
    sub = part.scene
    fixed = np.ones(sub.num_frames, bool) if fixed_all else np.zeros(sub.num_frames, bool)
    fixed[int(np.argmax(np.bincount(sub.obs_frame, minlength=sub.num_frames)))] = True
    t = sub.frame_translations if fixed_all else np.zeros((sub.num_frames, 3))
    return sub, build_residual_model(sub, fixed, t, rig_scale=rig_scale)


def _compare(model, sigma, norm="inf", weights=None, min_depth=1.0):
    """Solve with fast and Clarabel; assert equal optimum and outlier set; return both results."""
    lp = build_slack_lp(model, sigma, weights, norm=norm, min_depth=min_depth)
    fast = get_backend("fast").solve(lp, SolverOptions())
    ref = get_backend("clarabel").solve(lp, SolverOptions())
    assert ref.status.ok
    assert fast.backend == "fast", fast.message  # converged by itself, no fallback
    assert fast.status == SolverStatus.OPTIMAL
    assert lp.violation(fast.x) <= 1e-7 * (1 + np.abs(lp.b_ub).max())
    # relative to the objective; when the optimum is ~0 (no outliers) both solvers stop at an absolute gap of
    # ~tolerance (1e-8), so the objectives may differ by a few times that
    assert abs(fast.objective - ref.objective) <= max(REL_TOL * abs(ref.objective), 10 * SolverOptions().tolerance)
    outliers, ratios = [], []
    for res in (fast, ref):
        theta = res.x[lp.info["theta"]]
        slack = minimal_slack(model, theta, sigma, norm)
        outliers.append(outlier_mask(slack, model.depths(theta), sigma, 0.25))
        ratios.append(slack / (0.25 * sigma * model.depths(theta)))
    # identical outlier sets, except observations within TIE of the threshold in one of the two solutions:
    # at tolerance 1e-8 the two solvers' points differ by ~1e-6, which moves such ratios across 1
    tie = (np.abs(ratios[0] - 1) < TIE) | (np.abs(ratios[1] - 1) < TIE)
    np.testing.assert_array_equal(outliers[0][~tie], outliers[1][~tie])
    assert np.sum(outliers[0] != outliers[1]) <= max(2, 1e-3 * len(sigma))
    return fast, ref, outliers[0]


@pytest.mark.parametrize(
    "frames, points, cams, ratio, camera_model, norm",
    [
        (10, 300, 1, 0.0, "SIMPLE_RADIAL", "inf"),  # 3k observations, no outliers
        (12, 400, 2, 0.1, "OPENCV", "inf"),  # ~9.6k, rig of two cameras
        (15, 300, 1, 0.3, "OPENCV", "1"),  # 4.5k, 30% outliers, L1 norm
        (20, 300, 2, 0.2, "OPENCV", "inf"),  # 12k, rig
    ],
)
def test_matches_clarabel_on_synthetic(frames, points, cams, ratio, camera_model, norm):
    syn = make_scene(num_frames=frames, num_points=points, cameras_per_rig=cams, outlier_ratio=ratio,
                     camera_model=camera_model, seed=frames)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    sigma = 3.0 * scene.obs_norm_per_px
    _, _, out = _compare(model, sigma, norm=norm)
    if ratio > 0:  # the estimator finds the injected outliers (sanity of the common optimum)
        assert out.sum() >= 0.8 * ratio * scene.num_observations


def test_matches_clarabel_depth_weighted():
    syn = make_scene(num_frames=10, num_points=300, outlier_ratio=0.15, camera_model="OPENCV", seed=3)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    sigma = 3.0 * scene.obs_norm_per_px
    fast, _, _ = _compare(model, sigma)
    theta = fast.x[: model.num_variables]
    _compare(model, sigma, weights=1.0 / np.maximum(model.depths(theta), 1.0))


def test_matches_clarabel_on_real_model():
    data = _data_dir()
    if data is None or not (data / "drone_indoor_tello" / "sparse" / "0").exists():
        pytest.skip("shared data not available")
    rec = read_reconstruction(data / "drone_indoor_tello" / "sparse" / "0")
    scene = scene_from_reconstruction(rec)
    angles = np.degrees(scene.triangulation_angles())
    # as clean(): far points stay out; the first 30 frames keep the test short (~10k observations)
    sub = subset(scene, (angles >= 0.5)[scene.obs_point] & (scene.obs_frame < 30)).scene
    sub, model = _model_like_clean(sub)
    sigma = 2.0 * sub.obs_norm_per_px  # below the model's own errors: outliers for the two solvers to agree on
    _, _, out = _compare(model, sigma)
    assert out.sum() > 0
    # the README: on the uncorrupted models (all errors <= 4 px as shipped) l1's own rule with sigma auto
    # (tau = the mapper's 4 px) removes nothing; here the whole model, solved by fast itself
    res = clean(rec, CleanOptions(decision="estimator"))
    assert res.before.max <= 4.0
    assert res.counts["removed_outliers"] == 0
    assert [c["backend"] for c in res.components if c["status"] == "solved"] == ["fast"]


def test_badly_scaled_far_points_and_wide_depth_range():
    """Points moved 200x farther (depths ~1..1000 in the LP gauge) with consistent observations."""
    syn = make_scene(num_frames=12, num_points=300, outlier_ratio=0.1, camera_model="OPENCV", seed=5)
    scene = scene_from_reconstruction(syn.reconstruction)
    rng = np.random.default_rng(0)
    far = rng.random(scene.num_points) < 0.2
    centre = scene.image_centers().mean(axis=0)
    X = scene.points.copy()
    X[far] = centre + 200.0 * (X[far] - centre)
    X[~far & (rng.random(scene.num_points) < 0.3)] *= 0.05  # and some very close to the origin
    residual, _ = scene.normalized_residuals()  # keep each observation's noise/outlier offset
    xc = scene.camera_points(points=X)
    scene.obs_uv = xc[:, :2] / xc[:, 2:3] + residual
    scene.points = X
    keep = (xc[:, 2] > 0)
    _, model = _model_like_clean(subset(scene, keep).scene)
    sigma = 3.0 * subset(scene, keep).scene.obs_norm_per_px
    fast, _, _ = _compare(model, sigma)
    depths = model.depths(fast.x[: model.num_variables])
    assert depths.max() / depths.min() > 100  # the LP really spans a wide depth range


def test_infeasible_depth_constraints_reported():
    """All frames fixed with a common centre, one frame turned around: no point is in front of both."""
    syn = make_scene(num_frames=4, num_points=100, outlier_ratio=0.0, seed=1)
    scene = scene_from_reconstruction(syn.reconstruction)
    flip = np.diag([-1.0, 1.0, -1.0])
    scene.frame_rotations = scene.frame_rotations.copy()
    scene.frame_rotations[1] = flip @ scene.frame_rotations[0]
    scene.frame_rotations[0] = scene.frame_rotations[0]
    t = np.zeros((scene.num_frames, 3))
    model = build_residual_model(scene, np.ones(scene.num_frames, bool), t)
    lp = build_slack_lp(model, 3.0 * scene.obs_norm_per_px)
    assert get_backend("clarabel").solve(lp, SolverOptions()).status == SolverStatus.INFEASIBLE
    res = get_backend("fast").solve(lp, SolverOptions())
    assert res.status == SolverStatus.INFEASIBLE
    assert res.x is None


def _lp_without_blocks():
    """A slack LP without the block hints ``fast`` reads: it cannot recognise it."""
    syn = make_scene(num_frames=5, num_points=100, outlier_ratio=0.1, seed=2)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    lp = build_slack_lp(model, 3.0 * scene.obs_norm_per_px)
    return LinearProgram(lp.c, lp.A_ub, lp.b_ub, lp.lb, lp.ub, info={"theta": lp.info["theta"]})


def test_unrecognised_lp_falls_back_to_clarabel(caplog):
    bare = _lp_without_blocks()
    with caplog.at_level(logging.INFO, logger="colmap_linf"):
        res = get_backend("fast").solve(bare, SolverOptions())
    assert res.backend == "clarabel" and res.status.ok
    assert any("falling back to Clarabel" in r.getMessage() for r in caplog.records)
    ref = get_backend("clarabel").solve(bare, SolverOptions())
    assert abs(res.objective - ref.objective) <= REL_TOL * ref.objective


def test_no_convergence_falls_back_to_clarabel(caplog):
    syn = make_scene(num_frames=5, num_points=100, outlier_ratio=0.1, seed=2)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    lp = build_slack_lp(model, 3.0 * scene.obs_norm_per_px)
    with caplog.at_level(logging.INFO, logger="colmap_linf"):
        res = get_backend("fast").solve(lp, SolverOptions(max_iterations=3))
    # Clarabel gets the same 3-iteration budget, so it cannot be optimal either; what matters is the hand-over
    assert res.backend == "clarabel"
    assert any("no convergence after 3 iterations" in r.getMessage() for r in caplog.records)


def test_objective_target_decisions_are_certificates():
    """``objective_target``: BELOW_TARGET returns an exactly feasible x with c.x <= target, ABOVE_TARGET a dual
    bound that is a lower bound on Clarabel's optimum; both stop before the optimum; without a decision at the
    iteration limit fast says so instead of falling back; Clarabel ignores the target."""
    syn = make_scene(num_frames=6, num_points=120, outlier_ratio=0.1, seed=3)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    lp = build_slack_lp(model, 2.0 * scene.obs_norm_per_px)
    ref = get_backend("clarabel").solve(lp, SolverOptions())
    full = get_backend("fast").solve(lp, SolverOptions())
    opt = ref.objective
    assert opt > 1e-3 and full.status == SolverStatus.OPTIMAL
    above = get_backend("fast").solve(lp, SolverOptions(objective_target=0.5 * opt))
    assert above.backend == "fast" and above.status == SolverStatus.ABOVE_TARGET
    assert 0.5 * opt < above.dual_bound <= opt * (1 + REL_TOL)
    assert above.iterations < full.iterations
    below = get_backend("fast").solve(lp, SolverOptions(objective_target=2.0 * opt))
    assert below.backend == "fast" and below.status == SolverStatus.BELOW_TARGET and below.dual_bound is None
    assert lp.violation(below.x) <= 0.0 and opt * (1 - REL_TOL) <= below.objective <= 2.0 * opt
    assert below.iterations < full.iterations
    stuck = get_backend("fast").solve(lp, SolverOptions(objective_target=opt, max_iterations=3))
    assert stuck.backend == "fast" and stuck.status == SolverStatus.ITERATION_LIMIT and stuck.x is None
    other = get_backend("clarabel").solve(lp, SolverOptions(objective_target=0.5 * opt))
    assert other.status.ok and other.objective == pytest.approx(opt, rel=1e-12)


def test_clean_same_removed_set_with_fast_and_clarabel():
    # one camera per frame (no sensor offsets): fast solves the component itself
    syn = make_scene(num_frames=8, num_points=300, outlier_ratio=0.1, camera_model="OPENCV", seed=4)
    a = clean(syn.reconstruction, CleanOptions(solver="fast", sigma=3.0))
    b = clean(syn.reconstruction, CleanOptions(solver="clarabel", sigma=3.0))
    assert [c["backend"] for c in a.components] == ["fast"]
    assert [c["backend"] for c in b.components] == ["clarabel"]
    np.testing.assert_array_equal(a.removed, b.removed)
    assert a.num_removed_outliers > 0
    assert abs(a.components[0]["objective"] - b.components[0]["objective"]) <= REL_TOL * b.components[0]["objective"]


@pytest.mark.parametrize(
    "frames, points, cams, ratio, norm",
    [
        (8, 300, 2, 0.1, "inf"),  # 4.8k observations, rig of two cameras with sensor offsets
        (10, 400, 3, 0.2, "inf"),  # 12k, three cameras, 20% outliers
        (8, 300, 3, 0.1, "1"),  # 7.2k, three cameras, L1 norm
    ],
)
def test_rig_scale_column_solved_by_fast(frames, points, cams, ratio, norm):
    """A rig's sensor offsets add the scale column lambda, the border of fast's frame Schur system: fast solves
    the LP itself (no fallback) to Clarabel's optimum, the same lambda and the same outliers."""
    syn = make_scene(num_frames=frames, num_points=points, cameras_per_rig=cams, outlier_ratio=ratio,
                     camera_model="OPENCV", seed=frames + cams)
    scene = scene_from_reconstruction(syn.reconstruction)
    assert np.any(scene.sensor_translations != 0)
    _, model = _model_like_clean(scene, rig_scale=True)
    lam = model.layout.scale_column
    assert lam == model.num_variables - 1
    sigma = 3.0 * scene.obs_norm_per_px
    assert build_slack_lp(model, sigma, norm=norm).info["blocks"]["scale_column"] == lam
    fast, ref, out = _compare(model, sigma, norm=norm)
    assert out.sum() >= 0.8 * ratio * scene.num_observations
    assert fast.x[lam] == pytest.approx(ref.x[lam], rel=1e-5) and fast.x[lam] > 0


def test_clean_rig_with_sensor_offsets_solved_by_fast():
    """clean() on a rig with sensor offsets: fast solves the scale-column LP itself, the same removed set."""
    syn = make_scene(num_frames=8, num_points=300, cameras_per_rig=2, outlier_ratio=0.1, camera_model="OPENCV",
                     seed=4)
    assert np.any(scene_from_reconstruction(syn.reconstruction).sensor_translations != 0)
    a = clean(syn.reconstruction, CleanOptions(solver="fast", sigma=3.0))
    b = clean(syn.reconstruction, CleanOptions(solver="clarabel", sigma=3.0))
    assert [c["backend"] for c in a.components] == ["fast"]
    np.testing.assert_array_equal(a.removed, b.removed)
    assert a.num_removed_outliers > 0
    assert abs(a.components[0]["objective"] - b.components[0]["objective"]) <= REL_TOL * b.components[0]["objective"]


def _kernel_runs(lp, monkeypatch):
    """Solve lp with the numpy path, the numba kernels and the compiled ones; also one Newton direction from the
    same state."""
    from colmap_linf.solvers import fast_ipm

    out = {}
    for kernels in ("numpy", "numba", "c"):
        monkeypatch.setattr(fast_ipm, "KERNELS", kernels)
        res = get_backend("fast").solve(lp, SolverOptions())
        assert res.backend == "fast" and res.status == SolverStatus.OPTIMAL, res.message
        nb = fast_ipm._load_kernels()
        assert (None if nb is None else nb.__name__.rsplit(".", 1)[-1]) == {"numpy": None, "numba": "_fast_kernels",
                                                                             "c": "_ckernels"}[kernels]
        B = fast_ipm._extract(lp, nb)
        assert (B.nb is None) == (kernels == "numpy")
        rng = np.random.default_rng(1)
        z, y = rng.uniform(0.1, 2, (5, B.N)), rng.uniform(0.1, 2, (5, B.N))
        s, ys = rng.uniform(0.1, 2, B.N), rng.uniform(0.1, 2, B.N)
        theta = rng.normal(size=B.M)
        r = fast_ipm._residuals(B, theta, s, z, y, ys)
        fac = fast_ipm._normal_solver(B, y / z, ys / s)
        d = fast_ipm._direction(B, fac, y / z, r.rp, r.rd_t, r.rd_s, z, y, s, ys, z * y, s * ys)
        scalars = (r.max_rp, r.max_rd_s, r.pobj, r.by, r.zy, r.max_slack_aty, d.primal_step, d.dual_step)
        out[kernels] = (res, (r.rp, r.rd_t, r.rd_s, d.theta, d.s, d.z, d.y, d.ys), np.array(scalars))
    return out


def _assert_kernels_agree(out):
    """numpy and numba: the same iterations, the same solution to 1e-9; the compiled kernels and numba's: the same
    bits (the same arithmetic in the same order, no fused multiply-add: colmap_linf/_ckernels.c)."""
    (r1, v1, c1), (r2, v2, c2) = out["numba"], out["c"]
    assert r2.iterations == r1.iterations and r2.x.tobytes() == r1.x.tobytes()
    assert all(a.tobytes() == b.tobytes() for a, b in zip(v1, v2)) and c2.tobytes() == c1.tobytes()
    (r0, v0, c0), (r1, v1, c1) = out["numpy"], out["numba"]
    assert r0.iterations == r1.iterations
    assert abs(r0.objective - r1.objective) <= 1e-9 * max(1.0, abs(r0.objective))
    np.testing.assert_allclose(r1.x, r0.x, rtol=0, atol=1e-9 * max(1.0, np.abs(r0.x).max()))
    for a, b in zip(v0, v1):
        np.testing.assert_allclose(b, a, rtol=0, atol=1e-9 * max(1.0, np.abs(a).max()))
    np.testing.assert_allclose(c1, c0, rtol=1e-9)


@pytest.mark.parametrize(
    "frames, points, track, cams, norm, dense_schur_max, rig_scale, chunk",
    [
        (12, 300, -1, 2, "inf", None, False, None),  # every point in every frame, rig: dense BLAS Schur assembly
        (40, 1500, 5, 1, "1", None, False, None),  # tracks of 5 images: Schur accumulated pair by pair
        (40, 1500, 5, 1, "inf", 30, False, None),  # frame system above DENSE_SCHUR_MAX: sparse Schur and sparse LU
        (12, 300, -1, 3, "inf", None, True, None),  # rig with sensor offsets: the scale column as the Schur border
        # the observation passes split into chunks on threads (solvers/_chunks.py): 7-8 chunks of ~900
        (12, 300, -1, 2, "inf", None, False, 900),
        (40, 1500, 5, 1, "1", None, False, 900),
        (12, 300, -1, 3, "inf", None, True, 900),
    ],
)
def test_numba_and_numpy_kernels_agree(frames, points, track, cams, norm, dense_schur_max, rig_scale, chunk,
                                       monkeypatch):
    pytest.importorskip("numba")
    pytest.importorskip("colmap_linf._ckernels")
    from colmap_linf.solvers import _chunks, fast_ipm

    if dense_schur_max is not None:
        monkeypatch.setattr(fast_ipm, "DENSE_SCHUR_MAX", dense_schur_max)
    if chunk is not None:
        monkeypatch.setattr(_chunks, "CHUNK_OBSERVATIONS", chunk)
        monkeypatch.setenv("COLMAP_LINF_FAST_THREADS", "2")
    syn = make_scene(num_frames=frames, num_points=points, cameras_per_rig=cams, outlier_ratio=0.1,
                     camera_model="OPENCV", seed=3, track_length=track)
    scene = scene_from_reconstruction(syn.reconstruction)
    sub, model = _model_like_clean(scene, rig_scale=rig_scale)
    sigma = np.full(sub.num_observations, 2.0) * sub.obs_norm_per_px
    lp = build_slack_lp(model, sigma, norm=norm)
    assert ("scale_column" in lp.info["blocks"]) == rig_scale
    if chunk is not None:
        assert len(fast_ipm._extract(lp, fast_ipm._load_kernels()).chunks) - 1 >= 7
    out = _kernel_runs(lp, monkeypatch)
    _assert_kernels_agree(out)
    ref = get_backend("clarabel").solve(lp, SolverOptions())
    assert abs(out["numba"][0].objective - ref.objective) <= REL_TOL * max(abs(ref.objective), 1e-3)


@pytest.mark.parametrize("frames, points, track, cams, rig_scale", [
    (20, 400, -1, 1, False),  # every point in every frame: the dense Schur assembly
    (40, 1500, 5, 1, False),  # tracks of 5 images: the pair-by-pair Schur assembly
    (12, 300, -1, 3, True),  # a rig with sensor offsets: the scale column as the Schur border
])
@pytest.mark.parametrize("kernels", ["c", "numba"])
def test_kernel_threads_give_the_same_bits(frames, points, track, cams, rig_scale, kernels, monkeypatch):
    """The chunks of an observation pass depend on the LP only: 1, 2 and 3 threads give the same bits (the
    iterate, the iteration count), and 8 chunks agree with one chunk to rounding; with the compiled kernels
    and with numba's."""
    pytest.importorskip("numba" if kernels == "numba" else "colmap_linf._ckernels")
    from colmap_linf.solvers import _chunks, fast_ipm

    monkeypatch.setattr(fast_ipm, "KERNELS", kernels)
    monkeypatch.setattr(fast_ipm, "SCHUR_CHUNK_PRODUCTS", 100)  # the pairwise Schur assembly split by threads too

    syn = make_scene(num_frames=frames, num_points=points, cameras_per_rig=cams, outlier_ratio=0.1,
                     camera_model="OPENCV", seed=4, track_length=track)
    scene = scene_from_reconstruction(syn.reconstruction)
    sub, model = _model_like_clean(scene, rig_scale=rig_scale)
    lp = build_slack_lp(model, np.full(sub.num_observations, 2.0) * sub.obs_norm_per_px)
    assert ("scale_column" in lp.info["blocks"]) == rig_scale
    runs = {}
    for chunk, threads in ((10**9, "1"), (1000, "1"), (1000, "2"), (1000, "3")):
        monkeypatch.setattr(_chunks, "CHUNK_OBSERVATIONS", chunk)
        monkeypatch.setenv("COLMAP_LINF_FAST_THREADS", threads)
        B = fast_ipm._extract(lp, fast_ipm._load_kernels())
        core = B.core or B
        chunks = len(B.chunks) - 1
        pc = core.point_chunks  # pair_v, dense_v: the passes' chunks as points and pairs, covering all of them
        assert len(pc) == chunks + 1 and pc[0] == 0 and pc[-1] == core.P and np.all(np.diff(pc) > 0)
        assert np.array_equal(core.pair_chunks, core.pair_start[pc])
        assert (core.schur_work is not None) == (track == 5)  # the pairwise Schur assembly (tracks of 5 images) ...
        if core.schur_work is not None:  # ... split into one frame range per thread
            assert len(fast_ipm._schur_frame_chunks(core.schur_work, int(threads))) - 1 == int(threads)
        res = get_backend("fast").solve(lp, SolverOptions())
        assert res.backend == "fast" and res.status == SolverStatus.OPTIMAL, res.message
        runs[chunk, threads] = (chunks, res)
    assert runs[10**9, "1"][0] == 1 and runs[1000, "1"][0] >= 4  # (cuts that fall in one point merge)
    one = runs[1000, "1"][1]
    for key in ((1000, "2"), (1000, "3")):
        res = runs[key][1]
        assert res.iterations == one.iterations and res.x.tobytes() == one.x.tobytes(), key
    serial = runs[10**9, "1"][1]
    assert abs(serial.objective - one.objective) <= 1e-9 * max(1.0, abs(serial.objective))


@pytest.mark.parametrize("kernels", ["c", "numba"])
def test_schur_and_pair_kernels_over_ranges_give_the_whole_call(kernels, monkeypatch):
    """pair_v, dense_v and schur_dense_pairs over a split of their pairs, points or frames write what one call
    over everything writes, bit for bit (each output entry belongs to one range; S is summed in point order)."""
    nb = pytest.importorskip("colmap_linf._ckernels" if kernels == "c" else "colmap_linf.solvers._fast_kernels")
    from colmap_linf.solvers import fast_ipm

    rng = np.random.default_rng(5)
    P, F = 40, 7
    frames = [np.sort(rng.choice(F + 1, size=rng.integers(2, 6), replace=False)) for _ in range(P)]
    pair_point = np.concatenate([np.full(len(f), j) for j, f in enumerate(frames)]).astype(np.int64)
    pair_frame = np.concatenate(frames).astype(np.int64)  # sorted by frame within a point, the dummy F last
    pair_start = np.searchsorted(pair_point, np.arange(P + 1)).astype(np.int64)
    Q = len(pair_point)
    L = np.column_stack([rng.uniform(1, 2, P), rng.normal(size=P), rng.uniform(1, 2, P), rng.normal(size=P),
                         rng.normal(size=P), rng.uniform(1, 2, P)])
    Kpf, Kff = rng.normal(size=(Q, 3, 3)), rng.normal(size=(F + 1, 3, 3))
    V1, V2 = np.empty((Q, 3, 3)), np.full((Q, 3, 3), np.nan)
    nb.pair_v(L, Kpf, pair_point, V1, 0, Q)
    for lo, hi in ((12, Q), (11, 12), (0, 11)):  # last range first: a call writing outside its range shows
        nb.pair_v(L, Kpf, pair_point, V2, lo, hi)
    assert V1.tobytes() == V2.tobytes()
    D1, D2 = np.empty((3 * P, 3 * F)), np.full((3 * P, 3 * F), np.nan)
    nb.dense_v(V1, pair_start, pair_frame, F, D1, 0, P)
    for lo, hi in ((9, P), (9, 9), (0, 9)):
        nb.dense_v(V1, pair_start, pair_frame, F, D2, lo, hi)
    assert D1.tobytes() == D2.tobytes() and np.count_nonzero(D1) == 9 * int(np.sum(pair_frame < F))
    S1, S2 = np.empty((3 * F, 3 * F)), np.full((3 * F, 3 * F), np.nan)
    nb.schur_dense_pairs(V1, pair_frame, pair_start, Kff, F, S1, 0, F)
    work = fast_ipm._schur_work(pair_start, pair_point, pair_frame, F)
    monkeypatch.setattr(fast_ipm, "SCHUR_CHUNK_PRODUCTS", 10)
    cuts = fast_ipm._schur_frame_chunks(work, 3)
    assert len(cuts) == 4 and cuts[0] == 0 and cuts[-1] == F and np.all(np.diff(cuts) > 0)
    for lo, hi in zip(cuts[-2::-1], cuts[:0:-1]):
        nb.schur_dense_pairs(V1, pair_frame, pair_start, Kff, F, S2, int(lo), int(hi))
    assert S1.tobytes() == S2.tobytes()
    expect = -D1.T @ D1
    for f in range(F):
        expect[3 * f: 3 * f + 3, 3 * f: 3 * f + 3] += Kff[f]
    lower = np.arange(3 * F)[:, None] // 3 >= np.arange(3 * F)[None, :] // 3  # the block lower triangle
    assert np.allclose(S1[lower], expect[lower], atol=1e-10) and not np.any(S1[~lower])
    if kernels == "c":  # the compiled kernels check the ranges
        for bad in ((-1, 3), (3, 2), (0, F + 1)):
            with pytest.raises(ValueError, match="sizes"):
                nb.schur_dense_pairs(V1, pair_frame, pair_start, Kff, F, S2, *bad)
        with pytest.raises(ValueError, match="sizes"):
            nb.pair_v(L, Kpf, pair_point, V2, 0, Q + 1)
        with pytest.raises(ValueError, match="sizes"):
            nb.dense_v(V1, pair_start, pair_frame, F, D2, 0, P + 1)
        with pytest.raises(ValueError, match="sizes"):  # the right number of entries in the wrong shape
            nb.schur_dense_pairs(V1, pair_frame, pair_start, Kff, F, np.empty((F, 9 * F)), 0, F)
        with pytest.raises(ValueError, match="sizes"):
            nb.dense_v(V1, pair_start, pair_frame, F, np.empty((P, 9 * F)), 0, P)


def test_schur_frame_chunks_cover_the_frames_once(monkeypatch):
    """The frame ranges of the pairwise Schur assembly start at 0, end at F and never overlap or repeat, whatever
    the work (none, one frame, plateaus, more threads than frames); about equal work per range; one range below
    SCHUR_CHUNK_PRODUCTS per thread."""
    from colmap_linf.solvers import fast_ipm

    monkeypatch.setattr(fast_ipm, "SCHUR_CHUNK_PRODUCTS", 1)
    for work, threads in ((np.zeros(5), 3), (np.array([7.0]), 4), (np.cumsum([5.0, 0, 0, 0, 5, 0, 5]), 3),
                          (np.cumsum(np.ones(3)), 8), (np.cumsum(np.arange(1.0, 41)), 4)):
        cuts = fast_ipm._schur_frame_chunks(work, threads)
        assert cuts[0] == 0 and cuts[-1] == len(work) and np.all(np.diff(cuts) > 0), (work, cuts)
        assert len(cuts) - 1 <= min(threads, len(work))
    cuts = fast_ipm._schur_frame_chunks(np.cumsum(np.arange(1.0, 41)), 4)  # rows of growing work: equal shares
    shares = np.diff(np.concatenate([[0.0], np.cumsum(np.arange(1.0, 41))])[cuts])
    assert len(cuts) == 5 and shares.max() <= 1.2 * shares.min()
    monkeypatch.setattr(fast_ipm, "SCHUR_CHUNK_PRODUCTS", 10**9)
    assert list(fast_ipm._schur_frame_chunks(np.cumsum(np.arange(1.0, 41)), 4)) == [0, 40]


def test_elementwise_kernels_compile_one_signature(monkeypatch):
    """The elementwise kernels get flat views of the (5, N) rows and the (N,) slacks alike: one compiled (and
    cached) signature each, so a process loads one entry per kernel from numba's cache, not one per shape."""
    pytest.importorskip("numba")
    from colmap_linf.solvers import fast_ipm

    monkeypatch.setattr(fast_ipm, "KERNELS", "numba")
    syn = make_scene(num_frames=6, num_points=100, outlier_ratio=0.1, seed=2)
    sub, model = _model_like_clean(scene_from_reconstruction(syn.reconstruction))
    lp = build_slack_lp(model, np.full(sub.num_observations, 2.0) * sub.obs_norm_per_px)
    res = get_backend("fast").solve(lp, SolverOptions())
    assert res.backend == "fast" and res.iterations > 0
    nb = fast_ipm._load_kernels()
    for kernel in (nb.step, nb.products_after_step, nb.corrector_target):
        assert [sig[0].ndim for sig in kernel.signatures] == [1], kernel


def test_fallback_is_labelled_with_the_solver_that_solved(monkeypatch):
    """The progress line names the backend that solved the LP ("clarabel" after a fallback), not "fast"."""
    from colmap_linf import solvers

    bare = _lp_without_blocks()
    steps = []
    monkeypatch.setattr(solvers.progress, "step", lambda msg, *a, **k: steps.append(msg))
    res = solvers.solve_or_raise(get_backend("fast"), bare, SolverOptions())
    assert res.backend == "clarabel"
    assert steps == [f"LP (clarabel, {res.iterations} iterations)"]


def test_kernel_import_runtime_error_falls_back_to_numpy(monkeypatch, caplog):
    """Without the compiled kernels (an install with no C compiler) fast tries numba's, and numba raises
    RuntimeError("cannot cache function ...") at import when no cache directory is writable: the numpy path
    solves instead, with one info line."""
    import builtins

    from colmap_linf.solvers import fast_ipm

    real_import = builtins.__import__

    def failing_import(name, globals=None, locals=None, fromlist=(), level=0):
        if "_ckernels" in (fromlist or ()) or name.endswith("_ckernels"):
            raise ImportError("no module named colmap_linf._ckernels")
        if "_fast_kernels" in (fromlist or ()) or name.endswith("_fast_kernels"):
            raise RuntimeError("cannot cache function 'rows': no locator available for file '...'")
        return real_import(name, globals, locals, fromlist, level)

    monkeypatch.setattr(fast_ipm, "KERNELS", "auto")
    monkeypatch.setattr(fast_ipm, "_KERNELS_BROKEN", [])
    monkeypatch.setattr(builtins, "__import__", failing_import)
    syn = make_scene(num_frames=5, num_points=100, outlier_ratio=0.1, seed=2)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    lp = build_slack_lp(model, 3.0 * scene.obs_norm_per_px)
    with caplog.at_level(logging.INFO, logger="colmap_linf"):
        assert fast_ipm._load_kernels() is None
        res = get_backend("fast").solve(lp, SolverOptions())
        res2 = get_backend("fast").solve(lp, SolverOptions())
    assert res.backend == "fast" and res.status == SolverStatus.OPTIMAL, res.message
    assert res2.backend == "fast" and res2.objective == res.objective
    assert any("numba kernels unavailable" in r.getMessage() and "numpy path" in r.getMessage()
               for r in caplog.records)
    assert len(fast_ipm._KERNELS_BROKEN) == 1  # logged once: the later solves do not retry the import
    monkeypatch.setattr(fast_ipm, "KERNELS", "numba")  # forced kernels: the error is not swallowed
    with pytest.raises(RuntimeError):
        fast_ipm._load_kernels()


# Clarabel's objective on the cup LP of clean() (89,054 observations) at tolerance 1e-11 (157 iterations,
# 2026-12-16); at its default 1e-8 Clarabel stops at 0.0224239366, 1.4e-8 (6e-7 relative) above the optimum
CUP_OPTIMUM = 0.022423922423443817


def test_cup_model_solved_by_fast_itself(monkeypatch):
    """The cup model's LP: its frame Schur complement turns numerically semidefinite near the optimum
    (dpotrf fails from iteration ~69 on). The former uniform diagonal shift (1e-14 x the largest entry)
    swamped the frames with small diagonals, the dual residual stalled near 5e-7 for 200 iterations and
    Clarabel took over (146 iterations, ~3 minutes). The pivoted semidefinite factorization converges."""
    from colmap_linf.solvers import fast_ipm

    data = _data_dir()
    if data is None or not (data / "cup_orbit_video" / "sparse" / "0").exists():
        pytest.skip("shared data not available")

    def no_fallback(self, lp, options, reason, spent):  # fail at once instead of minutes of Clarabel
        pytest.fail(f"fast fell back to Clarabel: {reason}")

    monkeypatch.setattr(fast_ipm.FastIPMBackend, "_fallback", no_fallback)
    rec = read_reconstruction(data / "cup_orbit_video" / "sparse" / "0")
    res = clean(rec, CleanOptions())
    (comp,) = res.components
    assert comp["observations"] == 89054 and comp["backend"] == "fast"
    # both solvers stop at an absolute gap of 1e-8 (the objective is 0.022): as _compare
    assert abs(comp["objective"] - CUP_OPTIMUM) <= max(REL_TOL * CUP_OPTIMUM, 10 * SolverOptions().tolerance)
    assert res.counts["removed_by_stage1"] == 0


def test_cup_crop_that_stalls_ends_on_its_best_iterate_not_on_clarabel(monkeypatch):
    """The first 200 frames of cup_orbit_video (48,367 observations): near the optimum the dual residual
    reaches 1.6e-8 (tolerance 1e-8) and then jumps to 1e-6 .. 4e-4; fast used to reach its 200 iterations
    and hand the LP to Clarabel (38.8 s). It now returns its best iterate as ALMOST_OPTIMAL (within
    ALMOST_FACTOR x tol of the stopping rule) once no better one came for ALMOST_PATIENCE iterations. The
    removed observations are Clarabel's, the objective Clarabel's within 1e-6 relative."""
    from colmap_linf.solvers import fast_ipm

    data = _data_dir()
    if data is None or not (data / "cup_orbit_video" / "sparse" / "0").exists():
        pytest.skip("shared data not available")
    rec = read_reconstruction(data / "cup_orbit_video" / "sparse" / "0")
    for f in sorted(rec.frames.keys())[200:]:
        rec.deregister_frame(f)
    for pid in [p for p, pt in rec.points3D.items() if pt.track.length() < 2]:
        rec.delete_point3D(pid)
    assert rec.compute_num_observations() == 48367
    statuses = []
    real = fast_ipm._ipm

    def recording(*args, **kw):
        out = real(*args, **kw)
        statuses.append(out.status)
        return out

    def no_fallback(self, lp, options, reason, spent):
        pytest.fail(f"fast fell back to Clarabel: {reason}")

    monkeypatch.setattr(fast_ipm, "_ipm", recording)
    monkeypatch.setattr(fast_ipm.FastIPMBackend, "_fallback", no_fallback)
    res = clean(rec, CleanOptions())
    monkeypatch.undo()
    (comp,) = res.components
    assert comp["backend"] == "fast" and comp["iterations"] < 100
    assert statuses == [SolverStatus.ITERATION_LIMIT]  # the loop's own end; _solve then returns the best iterate
    ref = clean(rec, CleanOptions(solver="clarabel"))
    assert abs(comp["objective"] - ref.components[0]["objective"]) <= 1e-6 * abs(ref.components[0]["objective"])
    assert len(res.removed) > 0
    assert {tuple(r) for r in np.asarray(res.removed).tolist()} == {tuple(r) for r in np.asarray(ref.removed).tolist()}


@pytest.mark.parametrize("name", ["bridge_drone_outdoor", "dancingq_arc_video", "drone_indoor_tello",
                                  "kinect_indoor_handheld", "table_ar_text"])
def test_real_models_solved_by_fast_itself(name, monkeypatch):
    """clean()'s LP of every other real model converges on fast (the cup model has its own test above).

    On an AMD EPYC (znver2) the bridge model's LP stalled in the last iterations: the complementarity fell to
    1e-20 while the dual residual grew from 1e-8 to 1e-3 ("stalled (tiny steps)" after 128 iterations, then
    Clarabel). The centring floor ``fast_ipm.MU_FLOOR`` keeps sigma mu at 0.1 tol (1 + |c.x|) / m, where the
    duality gap is already met: 66 iterations."""
    from colmap_linf.solvers import fast_ipm

    data = _data_dir()
    if data is None or not (data / name / "sparse" / "0").exists():
        pytest.skip("shared data not available")

    def no_fallback(self, lp, options, reason, spent):
        pytest.fail(f"fast fell back to Clarabel: {reason}")

    monkeypatch.setattr(fast_ipm.FastIPMBackend, "_fallback", no_fallback)
    res = clean(read_reconstruction(data / name / "sparse" / "0"), CleanOptions())
    assert [c["backend"] for c in res.components if c.get("status") == "solved"] == ["fast"]


@pytest.mark.parametrize("kernels", ["c", "numba"])
def test_lp_read_in_chunks_into_the_internal_order(kernels, monkeypatch):
    """The kernels read the LP EXTRACT_CHUNK observations at a time and write each block to its place in the
    internal (point, frame) order: with chunks of 97 the blocks are those of one chunk and of the numpy reader,
    bit for bit, and a non-finite coefficient in the last chunk is still not recognised (NotRecognised: the
    backend then hands the LP to Clarabel); with the compiled kernels and with numba's."""
    pytest.importorskip("numba" if kernels == "numba" else "colmap_linf._ckernels")
    from colmap_linf.solvers import fast_ipm

    monkeypatch.setattr(fast_ipm, "KERNELS", kernels)

    syn = make_scene(num_frames=6, num_points=120, outlier_ratio=0.1, camera_model="OPENCV", seed=3)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    rows_lp = build_slack_lp(model, 2.0 * scene.obs_norm_per_px)
    lp = LinearProgram(rows_lp.c, rows_lp.A_ub, rows_lp.b_ub, rows_lp.lb, rows_lp.ub, info=rows_lp.info)  # CSR only
    nb = fast_ipm._load_kernels()
    whole = fast_ipm._extract(lp, nb)
    assert whole.order is not None  # the LP is not in the internal order: the blocks are moved
    monkeypatch.setattr(fast_ipm, "EXTRACT_CHUNK", 97)
    chunked = fast_ipm._extract(lp, nb)
    for name in ("BasT", "T13", "ET", "b", "w", "pcol", "fcol", "order"):
        assert np.array_equal(getattr(chunked, name), getattr(whole, name)), name
    # the numpy reader's blocks (LP order), moved to the internal order: the same numbers in the same places
    M, N, _, _, _, pcol, fcol = fast_ipm._check_layout(lp)
    G, E = fast_ipm._read_blocks(lp.A_ub.tocsr(), N, M, pcol, fcol)
    assert np.array_equal(chunked.BasT, G[[0, 2, 4]][..., whole.order].transpose(2, 0, 1))
    assert np.array_equal(chunked.ET, E[:, whole.order].T)
    bad = lp.A_ub.tocsr(copy=True)
    obs = whole.N - 3  # in the last chunk
    bad.data[bad.indptr[4 * obs]] = np.nan
    bad_lp = LinearProgram(lp.c, bad, lp.b_ub, lp.lb, lp.ub, info=lp.info)
    with pytest.raises(fast_ipm.NotRecognised, match="non-finite"):
        fast_ipm._extract(bad_lp, nb)


def _bits(a):
    """The bits of a float array (np.array_equal on them also tells -0.0 from 0.0)."""
    return np.ascontiguousarray(a, float).view(np.uint64)


@pytest.mark.parametrize("kernels", ["c", "numba"])
@pytest.mark.parametrize("case", ["inf", "1 weighted", "scaled", "restricted", "points only"])
def test_slack_lp_rows_give_the_blocks_of_its_matrix_without_building_it(case, kernels, monkeypatch):
    """build_slack_lp hands fast its rows per observation (SlackBlocks) and builds the sparse matrix only
    when a backend reads A_ub: fast lays out the same blocks from the rows (the kernels' slack_basis, compiled
    and numba's) as from the matrix (bit for bit on the kernel path, equal values on the numpy path) and never
    builds the matrix."""
    pytest.importorskip("numba" if kernels == "numba" else "colmap_linf._ckernels")
    from colmap_linf.problem.feasibility import restrict, scale_residuals
    from colmap_linf.solvers import fast_ipm

    monkeypatch.setattr(fast_ipm, "KERNELS", kernels)

    syn = make_scene(num_frames=6, num_points=120, outlier_ratio=0.1, camera_model="OPENCV", seed=3)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene, fixed_all=case == "points only")
    rng = np.random.default_rng(4)
    sigma = 2.0 * scene.obs_norm_per_px[: model.num_observations] * rng.uniform(0.5, 2.0, model.num_observations)
    norm, weights = ("1", rng.uniform(0.5, 2.0, model.num_observations)) if case == "1 weighted" else ("inf", None)
    if case == "scaled":  # the rows read back from the scaled A (the L-inf levels' model)
        model = scale_residuals(model, rng.uniform(0.5, 2.0, model.num_observations))
    if case == "restricted":
        model, _ = restrict(model, rng.uniform(size=model.num_observations) < 0.7)
        sigma = sigma[: model.num_observations]
    lp = build_slack_lp(model, sigma, weights, norm=norm)
    assert lp.slack_blocks is not None and callable(lp._A_ub)
    nb = fast_ipm._load_kernels()
    paths = [nb] if nb is None else [nb, None]
    for kernels in paths:
        from_rows = fast_ipm._extract(lp, kernels)
        assert callable(lp._A_ub)  # the matrix was not built
        assert (from_rows.nb is None) == (kernels is None)  # the kernel path really ran (the basis exists)
        explicit = LinearProgram(lp.c, lp._A_ub(), lp.b_ub, lp.lb, lp.ub, info=lp.info)
        from_matrix = fast_ipm._extract(explicit, kernels)
        names = ("BasT", "T13", "ET") if kernels is not None else ("Bas", "T", "E")
        # the numpy reader of the matrix keeps its stored -0.0 entries (the kernel adds them to 0.0): values
        same = _bits if kernels is not None else np.asarray
        for name in (*names, "b", "w"):
            assert np.array_equal(same(getattr(from_rows, name)), same(getattr(from_matrix, name))), name
        for name in ("point", "frame", "pair", "order"):
            assert np.array_equal(getattr(from_rows, name), getattr(from_matrix, name)), name
    assert lp.A_ub is lp.A_ub and lp.num_constraints == lp.A_ub.shape[0]  # built once, on first use


@pytest.mark.parametrize("kernels", ["c", "numba"])
def test_slack_basis_over_ranges_checks_its_input(kernels, monkeypatch):
    """slack_basis (compiled and numba's) over observation ranges, last first, writes what one call writes; a
    non-finite row value is code 3 (fast: NotRecognised, the LP goes to Clarabel), rows whose basis does not
    span code 4 (the numpy path); both refuse an order entry outside 0..N-1 and wrong sizes."""
    pytest.importorskip("numba" if kernels == "numba" else "colmap_linf._ckernels")
    from colmap_linf.solvers import fast_ipm

    monkeypatch.setattr(fast_ipm, "KERNELS", kernels)
    nb = fast_ipm._load_kernels()
    syn = make_scene(num_frames=5, num_points=60, outlier_ratio=0.1, camera_model="OPENCV", seed=2)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    rows = np.ascontiguousarray(model.observation_rows())
    N = len(rows)
    sigma = np.random.default_rng(0).uniform(0.5, 2.0, N) * 1e-3
    order = np.random.default_rng(1).permutation(N).astype(np.int64)
    for l1 in (0, 1):
        whole_b, whole_t = np.empty((N, 3, 6)), np.empty((N, 2, 3))
        assert nb.slack_basis(rows, sigma, order, l1, 0, N, whole_b, whole_t) == 0
        part_b, part_t = np.full((N, 3, 6), np.nan), np.full((N, 2, 3), np.nan)
        cuts = [0, 7, N // 2, N]
        for lo, hi in reversed(list(zip(cuts[:-1], cuts[1:]))):
            assert nb.slack_basis(rows, sigma, order, l1, lo, hi, part_b, part_t) == 0
        assert _bits(part_b).tobytes() == _bits(whole_b).tobytes()
        assert _bits(part_t).tobytes() == _bits(whole_t).tobytes()
        # against the rows SlackBlocks.block computes, through basis
        from colmap_linf.problem.lp import SlackBlocks

        G = SlackBlocks(rows, sigma, "1" if l1 else "inf").block(0, N)[order]
        ref_b, ref_t = np.empty((N, 3, 6)), np.empty((N, 2, 3))
        assert nb.basis(np.ascontiguousarray(G), ref_b, ref_t)
        assert _bits(ref_b).tobytes() == _bits(whole_b).tobytes() and _bits(ref_t).tobytes() == _bits(whole_t).tobytes()
        # no order (empty): observation i at i (internal i of the permuted call is observation order[i])
        out_b, out_t = np.empty((N, 3, 6)), np.empty((N, 2, 3))
        identity = np.zeros(0, np.int64)
        assert nb.slack_basis(rows, sigma, identity, l1, 0, N, out_b, out_t) == 0
        assert _bits(out_b[order]).tobytes() == _bits(whole_b).tobytes()
        assert _bits(out_t[order]).tobytes() == _bits(whole_t).tobytes()
    bad = rows.copy()
    bad[N - 2, 2, 0] = np.inf
    assert nb.slack_basis(bad, sigma, identity, 0, 0, N, out_b, out_t) == 3
    flat = rows.copy()
    flat[3, 1] = flat[3, 0]  # a_p2 = a_p1: rows 0 and 2 of observation 3 coincide
    assert nb.slack_basis(flat, np.zeros(N), identity, 0, 0, N, out_b, out_t) == 4
    wrong = order.copy()
    wrong[5] = N
    with pytest.raises(ValueError, match="order entry"):
        nb.slack_basis(rows, sigma, wrong, 0, 0, N, out_b, out_t)
    with pytest.raises(ValueError, match="sizes"):
        nb.slack_basis(rows, sigma, order, 0, 0, N + 1, out_b, out_t)
    with pytest.raises(ValueError, match="sizes"):
        nb.slack_basis(rows, sigma[:-1], identity, 0, 0, N - 1, out_b, out_t)


def test_a_compiled_module_without_slack_basis_reads_slack_lps_on_the_numpy_path(monkeypatch):
    """A compiled module built from older sources (no ``slack_basis``): a slack LP given by its rows per
    observation is read and solved on the numpy path, to the optimum the kernels reach, not handed to Clarabel."""
    import types

    from colmap_linf.problem.lp import SlackBlocks
    from colmap_linf.solvers import fast_ipm

    nb = fast_ipm._load_kernels()
    if nb is None or not hasattr(nb, "slack_basis"):
        pytest.skip("no kernels with slack_basis")
    stale = types.SimpleNamespace(**{k: getattr(nb, k) for k in dir(nb) if not k.startswith("__")
                                     and k != "slack_basis"})
    syn = make_scene(num_frames=6, num_points=120, outlier_ratio=0.1, seed=3)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    lp = build_slack_lp(model, 2.0 * scene.obs_norm_per_px, layout_cache={})
    assert isinstance(lp.slack_blocks, SlackBlocks) and callable(lp._A_ub)  # the matrix not built
    assert fast_ipm._extract(lp, stale).nb is None and fast_ipm._extract(lp, nb).nb is nb
    full = get_backend("fast").solve(lp, SolverOptions())
    monkeypatch.setattr(fast_ipm, "_load_kernels", lambda: stale)
    old = get_backend("fast").solve(lp, SolverOptions())
    assert old.backend == "fast" and old.status == full.status == SolverStatus.OPTIMAL
    assert old.objective == pytest.approx(full.objective, rel=1e-7, abs=1e-9)
    assert callable(lp._A_ub)  # neither read the matrix


def test_slack_levels_lay_out_their_lps_once(monkeypatch):
    """The L-inf levels' LPs share one layout (SlackBlocks.layout_cache): the second LP reuses the first's, the
    blocks are those of a fresh layout, bit for bit, and a layout of other columns is not used (laid out anew)."""
    from colmap_linf.solvers import fast_ipm

    nb = fast_ipm._load_kernels()
    if nb is None:
        pytest.skip("neither the compiled nor the numba kernels")
    syn = make_scene(num_frames=6, num_points=120, outlier_ratio=0.1, camera_model="OPENCV", seed=3)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    cache = {}
    first = fast_ipm._extract(build_slack_lp(model, 2.0 * scene.obs_norm_per_px, layout_cache=cache), nb)
    assert len(cache) == 1
    layout = next(iter(cache.values()))
    second_lp = build_slack_lp(model, 3.0 * scene.obs_norm_per_px, layout_cache=cache)
    second = fast_ipm._extract(second_lp, nb)
    fresh = fast_ipm._extract(build_slack_lp(model, 3.0 * scene.obs_norm_per_px), nb)
    assert second.order is first.order and second.pair is first.pair and second.chunks is first.chunks
    assert fresh.order is not first.order and next(iter(cache.values())) is layout
    for name in ("BasT", "T13", "ET", "b", "w", "pcol", "fcol", "point", "frame", "pair", "pair_point",
                 "pair_frame", "pair_start", "chunks", "point_chunks", "pair_chunks", "order"):
        a, b = getattr(second, name), getattr(fresh, name)
        same = a is None and b is None or np.array_equal(np.asarray(a).view(np.uint8), np.asarray(b).view(np.uint8))
        assert same, name
    assert not np.array_equal(second.BasT, first.BasT)  # another level: other blocks on the same layout
    # the factorizations' temporaries are the layout's (allocated once per sequence), the results those of
    # fresh arrays: two factorizations in a row on the shared scratch, then one on fresh arrays, the same bits
    rng = np.random.default_rng(2)
    D, Ds = rng.uniform(0.1, 2.0, (5, second.N)), rng.uniform(0.1, 2.0, second.N)
    r_t, r_s = rng.normal(size=second.M), rng.normal(size=second.N)
    fast_ipm._normal_solver(first, D[::-1].copy(), Ds[::-1].copy())  # leaves other values in the scratch
    shared = fast_ipm._normal_solver(second, D, Ds).solve(r_t, r_s)
    assert second.scratch is layout.scratch and "Kpf" in layout.scratch and fresh.scratch is None
    assert ("Vd" in layout.scratch) == second.dense_schur
    alone = fast_ipm._normal_solver(fresh, D, Ds).solve(r_t, r_s)
    assert all(np.array_equal(_bits(a), _bits(b)) for a, b in zip(shared, alone))
    # above SCRATCH_MAX_BYTES nothing is kept (the 1M LP's 72 MB arrays): the same bits from fresh arrays
    monkeypatch.setattr(fast_ipm, "SCRATCH_MAX_BYTES", 0)
    big = {}
    third = fast_ipm._extract(build_slack_lp(model, 3.0 * scene.obs_norm_per_px, layout_cache=big), nb)
    bounded = fast_ipm._normal_solver(third, D, Ds).solve(r_t, r_s)
    assert third.scratch == {} and all(np.array_equal(_bits(a), _bits(b)) for a, b in zip(bounded, alone))
    # a layout is used only for the sizes (points, frames) it was made for, whatever the columns
    P, F, nfc = layout.sizes
    rows = second_lp.slack_blocks
    assert fast_ipm._cached_layout(rows, P, F, nfc, layout.pcol_lp, layout.fcol_lp, nb) is layout
    other_f = fast_ipm._cached_layout(rows, P, F + 1, nfc, layout.pcol_lp, layout.fcol_lp, nb)
    assert other_f is not layout and other_f.sizes == (P, F + 1, nfc)
    from colmap_linf.problem.feasibility import restrict

    sub, _ = restrict(model, np.arange(model.num_observations) % 5 != 0)
    other = fast_ipm._extract(build_slack_lp(sub, 2.0 * scene.obs_norm_per_px[: sub.num_observations],
                                             layout_cache=cache), nb)
    assert other.N == sub.num_observations and next(iter(cache.values())) not in (layout, other_f)
    assert np.array_equal(other.BasT, fast_ipm._extract(build_slack_lp(sub, 2.0 * scene.obs_norm_per_px[
        : sub.num_observations]), nb).BasT)


def test_residual_model_rows_are_those_of_its_matrices():
    """The rows per observation that build_residual_model keeps are the rows read back from A and C, bit for
    bit; a rig model (scale column) has none (its slack LP goes through the sparse matrix)."""
    from colmap_linf.problem.residuals import _observation_rows

    syn = make_scene(num_frames=6, num_points=120, outlier_ratio=0.1, camera_model="OPENCV", seed=3)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    assert "_rows" in model.__dict__  # kept by build_residual_model, not read back on the first call
    kept = model.observation_rows()
    assert kept.shape == (model.num_observations, 3, 6)
    assert np.array_equal(_bits(kept), _bits(_observation_rows(model)))
    theta = np.random.default_rng(0).normal(size=model.num_variables)
    point = model.layout.point_column[model.obs_point][:, None] + np.arange(3)
    frame = model.layout.frame_column[model.obs_frame][:, None] + np.arange(3)
    g = np.concatenate([theta[point], np.where(frame >= 0, theta[np.maximum(frame, 0)], 0.0)], axis=1)
    assert np.allclose(np.einsum("nks,ns->nk", kept[:, :2], g).ravel() + model.b, model.A @ theta + model.b)
    assert np.allclose(np.einsum("ns,ns->n", kept[:, 2], g) + model.d, model.depths(theta))
    _, rig = _model_like_clean(scene, rig_scale=True)
    assert rig.observation_rows() is None and build_slack_lp(rig, 1e-3).slack_blocks is None


def test_chunks_end_where_a_point_ends():
    """Each chunk of an observation pass writes its points' blocks alone: every cut falls between two points."""
    from colmap_linf.solvers import _chunks

    rng = np.random.default_rng(0)
    point = np.sort(rng.integers(0, 3000, 100_000))
    bounds = _chunks.chunk_bounds(point)
    assert bounds[0] == 0 and bounds[-1] == len(point) and len(bounds) - 1 == _chunks.MAX_CHUNKS
    assert np.all(np.diff(bounds) > 0)
    cuts = bounds[1:-1]
    assert np.all(point[cuts - 1] != point[cuts])
    one_point = _chunks.chunk_bounds(np.zeros(50_000, np.int64))  # one point's observations cannot be cut
    assert one_point.tolist() == [0, 50_000]
    assert _chunks.chunk_bounds(point[:_chunks.CHUNK_OBSERVATIONS * 2 - 1]).tolist() == [
        0, _chunks.CHUNK_OBSERVATIONS * 2 - 1]


def test_centring_floor_only_when_solving_to_optimality(monkeypatch):
    """The centring floor (fast_ipm.MU_FLOOR) is MU_FLOOR tol (1 + |c.x|) / m on a solve to optimality and 0 on
    a decision (objective_target: its dual bound needs the complementarity to go on falling)."""
    from colmap_linf.solvers import fast_ipm

    floors = []
    real = fast_ipm._predictor_corrector

    def record(B, fac, D, rp, rd_t, rd_s, v, mu, m, mu_floor=0.0, row=None):
        floors.append((mu_floor, m))
        return real(B, fac, D, rp, rd_t, rd_s, v, mu, m, mu_floor, row)

    monkeypatch.setattr(fast_ipm, "_predictor_corrector", record)
    syn = make_scene(num_frames=6, num_points=150, outlier_ratio=0.1, seed=1)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    lp = build_slack_lp(model, 2.0 * scene.obs_norm_per_px)
    res = get_backend("fast").solve(lp, SolverOptions())
    assert res.backend == "fast" and res.status == SolverStatus.OPTIMAL and floors
    tol = SolverOptions().tolerance
    assert all(f > 0 for f, _ in floors)
    last, m = floors[-1]
    assert last == pytest.approx(fast_ipm.MU_FLOOR * tol * (1 + res.objective) / m, rel=1e-3)
    floors.clear()
    res = get_backend("fast").solve(lp, SolverOptions(objective_target=0.5 * res.objective))
    assert res.status == SolverStatus.ABOVE_TARGET and floors and all(f == 0.0 for f, _ in floors)


def test_kernel_threads_setting(monkeypatch, caplog):
    from colmap_linf.solvers import _chunks

    monkeypatch.setenv("COLMAP_LINF_FAST_THREADS", "3")
    assert _chunks.kernel_threads() == 3
    monkeypatch.setenv("COLMAP_LINF_FAST_THREADS", "99")
    assert _chunks.kernel_threads() == _chunks.MAX_CHUNKS
    monkeypatch.setenv("COLMAP_LINF_FAST_THREADS", "two")
    with caplog.at_level(logging.WARNING, logger="colmap_linf"):
        n = _chunks.kernel_threads()
    assert 1 <= n <= _chunks.MAX_CHUNKS and any("not a positive integer" in r.getMessage() for r in caplog.records)
    monkeypatch.delenv("COLMAP_LINF_FAST_THREADS")

    class FakeDistributed:  # inside a Dask worker: one thread (the workers share out the cores)
        @staticmethod
        def get_worker():
            return object()

    monkeypatch.setitem(__import__("sys").modules, "distributed", FakeDistributed)
    assert _chunks.kernel_threads() == 1


def test_compiled_kernels_refuse_what_they_cannot_read():
    """The compiled kernels read C-contiguous float64 / int64 buffers: another dtype, a strided view, a read-only
    output or a wrong argument count is a TypeError, not a wrong read; int32 index arrays are widened."""
    ck = pytest.importorskip("colmap_linf._ckernels")
    x, dx = np.zeros(6), np.arange(6.0)
    ck.step(x, dx, 2.0)
    assert x.tolist() == (2.0 * dx).tolist()
    with pytest.raises(TypeError, match="float64"):
        ck.step(x.astype(np.float32), dx, 1.0)
    with pytest.raises(TypeError, match="C-contiguous"):
        ck.step(np.zeros(12)[::2], dx, 1.0)
    ro = np.zeros(6)
    ro.flags.writeable = False
    with pytest.raises(TypeError, match="writable"):
        ck.step(ro, dx, 1.0)
    with pytest.raises(TypeError, match="takes 3 arguments"):
        ck.step(x, dx)
    L = np.tile([1.0, 0.0, 1.0, 0.0, 0.0, 1.0], (2, 1))  # identity factors: V = Kpf
    Kpf = np.arange(18.0).reshape(2, 3, 3)
    for dtype in (np.int64, np.int32):
        V = np.empty((2, 3, 3))
        ck.pair_v(L, Kpf, np.array([1, 0], dtype), V, 0, 2)
        assert np.array_equal(V, Kpf)
    with pytest.raises(TypeError, match="int64"):
        ck.pair_v(L, Kpf, np.array([1.0, 0.0]), V, 0, 2)
    Y, dtheta = np.zeros((2, 3)), np.zeros(3 + 6)  # one frame, two points
    ck.points_backward(L, V, np.array([0, 1]), np.array([0, 0]), 1, Y, np.zeros(3), dtheta)
    with pytest.raises(ValueError, match="sizes"):  # dtf must have 3F entries (numba: dtheta[:3F] = dtf)
        ck.points_backward(L, V, np.array([0, 1]), np.array([0, 0]), 1, Y, np.zeros(4), dtheta)


def test_compiled_extract_reads_int32_and_int64_csr_arrays():
    """``extract`` reads the CSR index arrays as they come, int32 (scipy's) or int64, in any combination: the same
    blocks and the same code; a column outside the observation's slots is code 1."""
    ck = pytest.importorskip("colmap_linf._ckernels")
    import scipy.sparse as sp_

    from colmap_linf.solvers import fast_ipm

    syn = make_scene(num_frames=5, num_points=40, outlier_ratio=0.1, seed=4)
    scene = scene_from_reconstruction(syn.reconstruction)
    _, model = _model_like_clean(scene)
    lp = build_slack_lp(model, 2.0 * scene.obs_norm_per_px)
    M, N, _, _, _, pcol, fcol = fast_ipm._check_layout(lp)
    A = sp_.csr_matrix(lp.A_ub)
    assert A.indices.dtype == np.int32
    out = []
    for ip, ix in [(np.int32, np.int32), (np.int64, np.int64), (np.int32, np.int64), (np.int64, np.int32)]:
        G, E = np.empty((N, 5, 6)), np.empty((N, 4))
        code = ck.extract(A.indptr.astype(ip), A.indices.astype(ix), A.data, N, M, pcol, fcol, 0, N, G, E)
        out.append((code, G.tobytes(), E.tobytes()))
    assert out[0][0] == 0 and all(o == out[0] for o in out)
    bad = A.indices.copy()
    bad[0] = (pcol[0] + 3) % M if fcol[0] != (pcol[0] + 3) % M else (pcol[0] + 6) % M  # not one of its slots
    G, E = np.empty((N, 5, 6)), np.empty((N, 4))
    assert ck.extract(A.indptr, bad, A.data, N, M, pcol, fcol, 0, N, G, E) == 1
