"""``prox`` (Algorithm 1 of Eriksson & Isaksson, CVPR 2014) reaches the L-inf optimum; ``sh-prox`` removes
injected outliers."""

from __future__ import annotations

import numpy as np
import pytest

pycolmap = pytest.importorskip("pycolmap")

from colmap_linf.benchmarks.linf_reference import linf_bisection, max_scaled_error  # noqa: E402
from colmap_linf.colmap_io import scene_from_reconstruction  # noqa: E402
from colmap_linf.colmap_io.bundle_adjustment import make_ba_x_step  # noqa: E402
from colmap_linf.datasets.synthetic import make_scene  # noqa: E402
from colmap_linf.estimators.proximal_splitting import (  # noqa: E402
    ProxOptions,
    input_theta,
    prox_linf,
    prox_mixed_norm,
)
from colmap_linf.pipeline.clean import clean  # noqa: E402
from colmap_linf.pipeline.options import CleanOptions, RemovalReason  # noqa: E402
from colmap_linf.problem import build_residual_model  # noqa: E402
from colmap_linf.solvers import get_backend  # noqa: E402


@pytest.mark.parametrize("p", ["1", "2", "inf"])
def test_prox_operator_matches_its_optimality_conditions(p):
    rng = np.random.default_rng(int(p == "2") + 2 * int(p == "inf"))
    a = rng.normal(size=(300, 2)) * rng.exponential(1.0, size=(300, 1))
    lam = 5.0
    X, theta = prox_mixed_norm(a, lam, p)
    norm = {"1": lambda v: np.abs(v).sum(1), "2": lambda v: np.linalg.norm(v, axis=1),
            "inf": lambda v: np.abs(v).max(1)}[p]
    dual = {"1": lambda v: np.abs(v).max(1), "2": lambda v: np.linalg.norm(v, axis=1),
            "inf": lambda v: np.abs(v).sum(1)}[p]

    def objective(Y):
        return lam * norm(Y).max() + 0.5 * np.sum((Y - a) ** 2)

    # Moreau: Z = a - X lies on the boundary of the dual (q, 1) ball of radius lam
    assert abs(dual(a - X).sum() - lam) < 1e-8 * lam
    assert norm(X).max() <= theta + 1e-9
    # no random perturbation does better (the prox objective is strictly convex)
    f = objective(X)
    for _ in range(200):
        assert objective(X + 1e-3 * rng.normal(size=X.shape)) >= f - 1e-12


def _problem(num_frames, num_points, seed, camera_model="SIMPLE_RADIAL"):
    s = make_scene(num_frames=num_frames, num_points=num_points, outlier_ratio=0.0, seed=seed,
                   camera_model=camera_model)
    sc = scene_from_reconstruction(s.reconstruction)
    fixed = np.zeros(sc.num_frames, bool)
    fixed[0] = True
    model = build_residual_model(sc, fixed, np.zeros((sc.num_frames, 3)))
    return s, sc, model, input_theta(sc, model, 0)


@pytest.fixture(scope="module")
def small():
    s, sc, model, th0 = _problem(6, 60, seed=4)
    ref = linf_bisection(model, sc.obs_norm_per_px, get_backend("clarabel"), rel_tol=1e-5)
    return s, sc, model, th0, ref


def test_input_theta_reproduces_the_input_residuals(small):
    _, sc, model, th0, _ = small
    r, _ = sc.normalized_residuals()
    assert np.allclose(model.residuals(th0), r, atol=1e-12)


def test_prox_numpy_reaches_the_linf_optimum(small):
    _, sc, model, th0, ref = small
    assert ref.upper - ref.lower <= 1e-4 * ref.upper  # the bisection certificate is tight
    res = prox_linf(model, sc.obs_norm_per_px, th0, ProxOptions(x_step="numpy"))
    assert res.converged
    assert max_scaled_error(model, res.theta, sc.obs_norm_per_px) == pytest.approx(res.max_error, rel=1e-12)
    assert res.max_error >= ref.lower * (1 - 1e-6)  # nothing beats the certified lower bound
    assert res.max_error <= 1.01 * ref.upper
    assert res.max_error < 0.8 * max_scaled_error(model, th0, sc.obs_norm_per_px)


def test_prox_pycolmap_ba_reaches_the_linf_optimum(small):
    s, sc, model, th0, ref = small
    x_step = make_ba_x_step(s.reconstruction, sc, model, 0)
    res = prox_linf(model, sc.obs_norm_per_px, th0, ProxOptions(x_step="pycolmap"), x_step)
    assert x_step.ba.calls == res.iterations
    assert res.max_error >= ref.lower * (1 - 1e-6)
    assert res.max_error <= 1.01 * ref.upper
    # the input reconstruction is untouched by the working copy
    assert np.allclose(scene_from_reconstruction(s.reconstruction).obs_xy, sc.obs_xy)


@pytest.fixture(scope="module")
def small_fixed(small):
    """``small`` with every pose fixed (``--fix-cameras``): the pipeline's model and start (``_gauge``)."""
    from colmap_linf.estimators.proximal_splitting import ProxOptions as _O
    from colmap_linf.pipeline.component import _gauge

    s, sc, _, _, _ = small
    model, ref, _ = _gauge(sc, _O(), fix_cameras=True)
    th0 = model.theta_input
    lp_ref = linf_bisection(model, sc.obs_norm_per_px, get_backend("clarabel"), rel_tol=1e-5)
    return s, sc, model, ref, th0, lp_ref


def test_fixed_cameras_start_is_the_input_in_the_world_frame(small_fixed):
    from colmap_linf.pipeline.component import estimate_context

    s, sc, model, ref, _, _ = small_fixed
    assert model.layout.free_frames.size == 0
    ctx = estimate_context(s.reconstruction, sc, model, ref, ProxOptions(x_step="numpy"), quiet=True)
    r, _ = sc.normalized_residuals()
    # the prox start: no shift by the reference centre (every pose is fixed in the world frame)
    assert np.allclose(model.residuals(ctx.initial_theta), r, atol=1e-12)
    assert np.allclose(model.depths(ctx.initial_theta), sc.normalized_residuals()[1], atol=1e-12)


@pytest.mark.parametrize("x_step", ["numpy", "pycolmap"])
def test_prox_with_fixed_cameras_reaches_the_points_linf_optimum(small_fixed, x_step):
    s, sc, model, ref, th0, lp_ref = small_fixed
    step = make_ba_x_step(s.reconstruction, sc, model, ref) if x_step == "pycolmap" else None
    res = prox_linf(model, sc.obs_norm_per_px, th0, ProxOptions(x_step=x_step), step)
    assert res.converged
    assert res.max_error >= lp_ref.lower * (1 - 1e-6)
    assert res.max_error <= 1.01 * lp_ref.upper
    if step is not None:  # the BA moved the points only
        assert step.ba.options.refine_rig_from_world is False
        t, _ = step.ba.get_state()
        assert np.array_equal(t, sc.frame_translations)


@pytest.mark.parametrize("estimator", ["prox", "sh-prox"])
def test_prox_with_fixed_cameras_cleans_points_and_keeps_every_pose(estimator):
    s = make_scene(num_frames=6, num_points=80, outlier_ratio=0.06, seed=2)
    res = clean(s.reconstruction, CleanOptions(estimator=estimator, fix_cameras=True))
    for i in s.reconstruction.reg_image_ids():
        assert np.array_equal(s.reconstruction.images[i].cam_from_world().matrix(),
                              res.reconstruction.images[i].cam_from_world().matrix())
    truth = {tuple(x) for x in s.outliers.tolist()}
    # prox marks none itself: the refit stage decides; sh-prox's support sets (per point here) hold genuine
    # observations too, which the refit readmits (the same 29 of 29 and nothing else as with free cameras)
    if estimator == "prox":
        assert set(res.removed_reason.tolist()) == {RemovalReason.REFIT_OUTLIER}
    assert res.decision["cameras"] == "input"
    removed = {tuple(r[:2]) for r in res.removed.tolist()}
    assert len(truth) > 10
    assert removed == truth  # (before: prox 152 with 25 points deleted, sh-prox 53)
    assert res.counts["removed_points"] == 0


def test_sh_prox_removes_the_injected_outliers():
    s = make_scene(num_frames=6, num_points=80, outlier_ratio=0.06, seed=2)
    res = clean(s.reconstruction, CleanOptions(sigma=2.0, estimator="sh-prox"))
    truth = {tuple(x) for x in s.outliers.tolist()}
    removed = {tuple(r[:2]) for r, why in zip(res.removed.tolist(), res.removed_reason.tolist())
               if why == RemovalReason.OUTLIER}
    recall = len(removed & truth) / len(truth)
    assert len(truth) > 10
    assert recall >= 0.9
    assert res.estimator_info["final_max_over_sigma"] <= 1.0
    assert res.after.max < 2.0 * np.sqrt(2) + 1e-9  # every kept observation within sigma per coordinate
