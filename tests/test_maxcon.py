"""The generic MaxCon API: hyperplane fitting (Purkait, Zach & Eriksson, EMMCVPR 2017, section 6.1) against the
exact MIP optimum."""

import numpy as np
import pytest

from colmap_linf import maxcon

# small instances of the 250-point / 8-D experiment: the MIP proves each optimal in well under a second
# (0.03-0.6 s measured, one thread), so it runs without a time limit and nothing depends on the machine's load
INSTANCES = [(50, 3, 0.3, 0), (60, 3, 0.5, 1), (60, 4, 0.4, 0), (60, 4, 0.4, 1)]


@pytest.fixture(scope="module")
def solved():
    out = []
    for n, dim, ratio, seed in INSTANCES:
        prob, x_true, _ = maxcon.hyperplane_problem(n, dim, ratio, noise=0.1, outlier_range=10.0, eps=0.3, seed=seed)
        exact = maxcon.exact_maxcon(prob, box=5.0, time_limit=None)
        res = {name: maxcon.estimate(prob, name) for name in ("l1", "irlp", "irqp", "olsson", "sh", "linf")}
        out.append((prob, x_true, exact, res))
    return out


def test_mip_is_optimal_and_dominates_every_estimate(solved):
    for prob, x_true, exact, res in solved:
        assert exact.info["optimal"]
        assert np.all(np.abs(x_true) < 5.0)  # the truth lies in the MIP's box
        assert exact.consensus >= int(prob.consensus(x_true).sum())
        assert exact.consensus == round(exact.info["mip_objective"])
        bound = int(np.floor(exact.info["mip_bound"] + 1e-6))  # HiGHS's dual bound: no consensus exceeds it
        assert bound == exact.consensus
        for r in res.values():
            assert r.consensus <= bound


def test_irlp_reaches_the_exact_optimum_and_beats_one_l1_pass(solved):
    """The README: irlp reached the exact MIP optimum on every small hyperplane instance tested, the best
    consensus of the approximate methods."""
    gains = []
    for _, _, exact, res in solved:
        assert res["irlp"].consensus == exact.consensus
        assert all(res["irlp"].consensus >= r.consensus for r in res.values())
        gains.append(res["irlp"].consensus - res["l1"].consensus)
        assert res["irlp"].info["iterations"] <= 25
    assert sum(gains) > 0


def test_olsson_and_sh_reach_consensus_within_eps(solved):
    for prob, _, exact, res in solved:
        for name in ("olsson", "sh"):
            r = res[name]
            kept = ~r.estimate.outliers
            # every measurement they keep fits within eps at their final estimate
            assert np.all(prob.residuals(r.x)[kept] <= prob.eps * (1 + 1e-5))
            assert r.consensus >= 0.6 * exact.consensus


def test_kk_with_the_true_outlier_count():
    prob, _, out = maxcon.hyperplane_problem(60, 3, 0.3, seed=4)
    r = maxcon.estimate(prob, "kk", num_outliers=int(out.sum()), gap=1e-4)
    assert r.estimate.outliers.sum() <= out.sum()
    # the inlier noise is 0.1: the smallest threshold leaving m outliers is of that order
    assert r.info["gamma"] < 0.5


def test_quasiconvex_residuals_linf_matches_brute_force():
    """|a.x + b| / (c.x + d) in one dimension: the L-inf minimum against a dense grid."""
    rng = np.random.default_rng(0)
    n = 12
    a = rng.normal(size=(n, 1))
    b = rng.normal(size=n)
    c = rng.uniform(0.1, 1.0, size=(n, 1))
    d = rng.uniform(1.0, 2.0, size=n)
    prob = maxcon.MaxConProblem(a=a, b=b, eps=0.5, c=c, d=d)
    grid = np.linspace(-20, 20, 100001)
    den = c[:, :1] * grid + d[:, None]
    vals = np.where(den > 1e-9, np.abs(a[:, :1] * grid + b[:, None]) / np.where(den > 0, den, 1), np.inf).max(0)
    ref = float(vals.min())
    r = maxcon.estimate(prob, "linf", gap=1e-6)
    assert r.info["gamma_lower"] <= ref + 1e-9
    assert r.info["gamma_upper"] <= ref + 1e-5
