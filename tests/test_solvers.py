"""Every backend on tiny LPs with known optima, and against the cvxpy reference."""

import numpy as np
import pytest
import scipy.sparse as sp

from colmap_linf.colmap_io import scene_from_reconstruction
from colmap_linf.errors import SolverError
from colmap_linf.problem import LinearProgram, build_residual_model, build_slack_lp
from colmap_linf.solvers import BACKENDS, SolverOptions, SolverStatus, get_backend, solve_or_raise

BACKEND_NAMES = sorted(BACKENDS)


def lp(c, A, b, lb, ub):
    return LinearProgram(np.asarray(c, float), sp.csr_matrix(np.asarray(A, float)), np.asarray(b, float),
                         np.asarray(lb, float), np.asarray(ub, float))


TINY = {
    # min -x - y  s.t. x + 2y <= 4, 3x + y <= 6, x, y >= 0  -> x = 1.6, y = 1.2, obj -2.8
    "vertex": (lp([-1, -1], [[1, 2], [3, 1]], [4, 6], [0, 0], [np.inf, np.inf]), -2.8, [1.6, 1.2]),
    # min |x - 3| as  min t s.t. x - t <= 3, -x - t <= -3, free x, t >= 0 -> 0 at x = 3
    "abs": (lp([0, 1], [[1, -1], [-1, -1]], [3, -3], [-np.inf, 0], [np.inf, np.inf]), 0.0, [3.0, 0.0]),
    # box-bounded: min x - 2y with 0 <= x <= 1, -1 <= y <= 2 and x + y <= 2.5 -> x = 0, y = 2, obj -4
    "bounds": (lp([1, -2], [[1, 1]], [2.5], [0, -1], [1, 2]), -4.0, [0.0, 2.0]),
}


@pytest.mark.parametrize("backend", BACKEND_NAMES)
@pytest.mark.parametrize("name", sorted(TINY))
def test_tiny_lps_known_optimum(backend, name):
    problem, optimum, x_star = TINY[name]
    res = get_backend(backend).solve(problem)
    assert res.status.ok
    assert abs(res.objective - optimum) < 1e-6
    np.testing.assert_allclose(res.x, x_star, atol=1e-5)


@pytest.mark.parametrize("backend", BACKEND_NAMES)
def test_infeasible_is_reported(backend):
    # x <= -1 and x >= 1
    problem = lp([1.0], [[1.0], [-1.0]], [-1.0, -1.0], [-np.inf], [np.inf])
    res = get_backend(backend).solve(problem)
    assert res.status == SolverStatus.INFEASIBLE
    with pytest.raises(SolverError, match="infeasible"):
        solve_or_raise(get_backend(backend), problem, SolverOptions())


def _cvxpy_slack_optimum(model, sigma):
    cp = pytest.importorskip("cvxpy")
    N, M = model.num_observations, model.num_variables
    theta = cp.Variable(M)
    s = cp.Variable(N, nonneg=True)
    num = model.A @ theta + model.b
    depth = model.C @ theta + model.d
    cons = [cp.abs(num[0::2]) <= cp.multiply(sigma, depth) + s,
            cp.abs(num[1::2]) <= cp.multiply(sigma, depth) + s,
            depth >= 1]
    prob = cp.Problem(cp.Minimize(cp.sum(s)), cons)
    prob.solve(solver=cp.CLARABEL if "CLARABEL" in cp.installed_solvers() else None)
    return prob.value


def test_backends_agree_with_cvxpy_reference():
    from colmap_linf.datasets.synthetic import make_scene

    syn = make_scene(num_frames=5, num_points=60, noise_px=0.5, outlier_ratio=0.15, seed=11)
    scene = scene_from_reconstruction(syn.reconstruction)
    fixed = np.zeros(scene.num_frames, bool)
    fixed[0] = True
    model = build_residual_model(scene, fixed, np.zeros((scene.num_frames, 3)))
    sigma = 1.5 * scene.obs_norm_per_px
    problem = build_slack_lp(model, sigma)
    opts = SolverOptions(tolerance=1e-9)
    objectives = {name: get_backend(name).solve(problem, opts).objective for name in BACKEND_NAMES}
    reference = _cvxpy_slack_optimum(model, sigma)
    assert reference > 0  # the outliers need slack
    for name, value in objectives.items():
        assert abs(value - reference) <= 1e-6 * abs(reference), (name, value, reference)


def test_unknown_backend_is_an_input_error():
    from colmap_linf.errors import InputError

    with pytest.raises(InputError, match="unknown solver"):
        get_backend("simplex")
