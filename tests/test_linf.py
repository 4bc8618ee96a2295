"""L-inf: the bracket [gamma_lower, gamma_upper] against independent references."""

import numpy as np
import pytest
from est_helpers import sfm_model

from colmap_linf import estimators, maxcon
from colmap_linf.datasets.synthetic import make_scene
from colmap_linf.estimators.linf import linf_units, minimize_max_residual
from colmap_linf.problem.feasibility import residual_norms
from colmap_linf.solvers import SolverOptions, get_backend

cp = pytest.importorskip("cvxpy")


@pytest.fixture(scope="module")
def small():
    s = make_scene(num_frames=4, num_points=25, noise_px=1.0, outlier_ratio=0.05, outlier_offset_px=10.0, seed=11)
    model, px, _ = sfm_model(s.reconstruction)
    scaled, _ = linf_units(model, px)
    return scaled


def cvxpy_minimum(model, norm, tol=1e-7):
    """The minimum max error by an independent cvxpy formulation + bisection (Clarabel via cvxpy)."""
    A, b, C, d = model.A.toarray(), model.b, model.C.toarray(), model.d
    N = len(d)
    th = cp.Variable(A.shape[1])
    t = cp.Variable()
    g = cp.Parameter(nonneg=True)
    num = cp.reshape(A @ th + b, (N, 2), order="C")
    depth = C @ th + d
    if norm == "inf":
        cons = [cp.abs(num[:, 0]) <= g * depth + t, cp.abs(num[:, 1]) <= g * depth + t]
    elif norm == "1":
        cons = [cp.abs(num[:, 0]) + cp.abs(num[:, 1]) <= g * depth + t]
    else:
        cons = [cp.norm(num, 2, axis=1) <= g * depth + t]
    # min t: feasible at level g iff t <= 0
    prob = cp.Problem(cp.Minimize(t), cons + [depth >= 1, t >= -1])
    lo, hi = 0.0, 100.0
    while hi - lo > tol:
        g.value = 0.5 * (lo + hi)
        prob.solve(solver="CLARABEL")
        if t.value <= 1e-9:
            hi = g.value
        else:
            lo = g.value
    return 0.5 * (lo + hi)


@pytest.fixture(scope="module")
def references(small):
    return {norm: cvxpy_minimum(small, norm) for norm in ("inf", "1", "2")}


@pytest.mark.parametrize("method", ["bisection", "dinkelbach"])
@pytest.mark.parametrize("norm", ["inf", "1", "2"])
def test_bracket_contains_the_cvxpy_minimum(small, references, method, norm):
    sol = minimize_max_residual(small, norm, method, gap=1e-3)
    ref = references[norm]
    assert sol.gamma_lower <= ref + 1e-6  # the certificate never exceeds the true minimum
    assert sol.gamma_upper >= ref - 1e-6
    assert sol.gamma_upper - sol.gamma_lower <= 1e-3
    # gamma_upper is the max error of the returned estimate
    assert residual_norms(small, sol.theta, norm).max() == pytest.approx(sol.gamma_upper, rel=1e-12)


def test_clarabel_and_highs_give_the_same_minimum(small):
    a = minimize_max_residual(small, "inf", "dinkelbach", gap=1e-4, backend=get_backend("clarabel"))
    b = minimize_max_residual(small, "inf", "bisection", gap=1e-4, backend=get_backend("highs"))
    assert max(a.gamma_lower, b.gamma_lower) <= min(a.gamma_upper, b.gamma_upper) + 1e-9
    assert abs(a.gamma_upper - b.gamma_upper) <= 2e-4


def test_highs_finishes_an_imprecise_level_with_crossover(monkeypatch):
    """On the sample scene HiGHS's interior point ends one L-inf level imprecise ('Unknown' with crossover off:
    linf --solver highs failed); crossover 'choose' finishes it, and the bracket is Clarabel's."""
    from pathlib import Path

    from colmap_linf.colmap_io import read_reconstruction
    from colmap_linf.pipeline.clean import clean
    from colmap_linf.pipeline.options import CleanOptions
    from colmap_linf.solvers.highs_backend import HighsBackend

    messages = []
    solve = HighsBackend._solve
    monkeypatch.setattr(HighsBackend, "_solve", lambda self, lp, o: messages.append(solve(self, lp, o)) or
                        messages[-1])
    rec = read_reconstruction(Path(__file__).resolve().parents[1] / "sample_scenes" / "synthetic_outliers" / "sparse")
    a, b = (clean(rec, CleanOptions(estimator="linf", solver=solver)).estimator_info for solver in ("highs",
                                                                                                   "clarabel"))
    assert any("crossover" in r.message for r in messages)  # the imprecise level was finished by crossover
    assert all(r.status.ok for r in messages)
    assert max(a["gamma_lower"], b["gamma_lower"]) <= min(a["gamma_upper"], b["gamma_upper"]) + 1e-9
    assert abs(a["gamma_upper"] - b["gamma_upper"]) <= 1e-3 * b["gamma_upper"]


def test_linear_linf_matches_the_exact_lp():
    """Plain linear residuals: min max |a x + b| is one LP (scipy's simplex as the reference)."""
    from scipy.optimize import linprog

    prob, _, _ = maxcon.hyperplane_problem(60, 4, 0.3, seed=2)
    n, k = prob.a.shape
    A_ub = np.vstack([np.hstack([prob.a, -np.ones((n, 1))]), np.hstack([-prob.a, -np.ones((n, 1))])])
    b_ub = np.concatenate([-prob.b, prob.b])
    ref = linprog(np.r_[np.zeros(k), 1.0], A_ub=A_ub, b_ub=b_ub, bounds=[(None, None)] * (k + 1),
                  method="highs-ds").fun
    for method in ("bisection", "dinkelbach"):
        res = maxcon.estimate(prob, "linf", method=method, gap=1e-6)
        assert res.info["gamma_lower"] <= ref + 1e-7
        assert res.info["gamma_upper"] - ref <= 1e-6


def test_linf_estimator_reports_pixels(small):
    """Through the registered estimator with the pixel hint: bracket in px, gap <= 1e-3 px by default."""
    s = make_scene(num_frames=5, num_points=40, noise_px=0.5, outlier_ratio=0.0, seed=12)
    model, px, _ = sfm_model(s.reconstruction)
    linf = estimators.get("linf")
    res = linf.estimate(model, np.full(model.num_observations, 1e-3), linf.options_type(), get_backend("clarabel"),
                        SolverOptions(), px_per_norm=px)
    max_px = float(np.max(residual_norms(model, res.theta, "inf") * px))
    assert res.info["units"] == "px"
    assert res.info["gamma_upper_px"] == pytest.approx(max_px, rel=1e-9)
    assert 0 <= res.info["gamma_upper_px"] - res.info["gamma_lower_px"] <= 1e-3
    # 0.5 px Gaussian noise: the L-inf optimum lies well within a few sigma of the noise
    assert 0.2 < res.info["gamma_upper_px"] < 2.5
