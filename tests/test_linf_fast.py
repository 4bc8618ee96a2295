"""L-inf bisection on the ``fast`` solver (P_gamma as the L1-slack LP) against Clarabel's level programs."""

import numpy as np
import pytest
from est_helpers import sfm_model

import colmap_linf as cl
from colmap_linf import estimators
from colmap_linf.datasets.synthetic import make_scene
from colmap_linf.estimators.linf import SlackLevels, linf_units, minimize_max_residual
from colmap_linf.problem import build_slack_lp
from colmap_linf.problem.feasibility import build_level_program, residual_norms, restrict
from colmap_linf.solvers import SolverOptions, SolverStatus, get_backend, solve_program

from conftest import pairs

GAP = 1e-3  # pixels


def outlier_scene(seed):
    """8 frames, 150 points (1,200 observations), 0.5 px noise, 10% outliers >= 20 px per coordinate."""
    return make_scene(num_frames=8, num_points=150, noise_px=0.5, outlier_ratio=0.1, outlier_offset_px=20.0,
                      seed=seed)


@pytest.fixture(scope="module")
def scene():
    return outlier_scene(9)


@pytest.fixture(scope="module")
def models(scene):
    model, px, _ = sfm_model(scene.reconstruction)
    scaled, _ = linf_units(model, px)
    return model, px, scaled


@pytest.fixture(scope="module")
def clarabel_brackets(models):
    scaled = models[2]
    return {norm: minimize_max_residual(scaled, norm, "bisection", GAP, backend=get_backend("clarabel"))
            for norm in ("inf", "1")}


@pytest.mark.parametrize("norm", ["inf", "1"])
def test_bisection_on_fast_matches_clarabel(models, clarabel_brackets, norm):
    scaled = models[2]
    sol = minimize_max_residual(scaled, norm, "bisection", GAP, backend=get_backend("fast"))
    ref = clarabel_brackets[norm]
    # no level program and no Clarabel: every slack LP is decided on fast (a primal witness or a dual bound)
    assert [r.backend for r in sol.solves] == ["fast"] * len(sol.solves)
    assert sol.counts["certified_infeasible"] > 0 and sol.counts["witness_feasible"] > 0
    assert sol.counts["undecided"] == 0 and sol.counts["fast_undecided"] == 0
    assert {r.status for r in sol.solves[1:]} <= {SolverStatus.ABOVE_TARGET, SolverStatus.BELOW_TARGET}
    assert sol.gamma_upper - sol.gamma_lower <= GAP
    # both brackets hold the true minimum: they overlap, and the upper ends agree within the gap
    assert max(sol.gamma_lower, ref.gamma_lower) <= min(sol.gamma_upper, ref.gamma_upper) + 1e-9
    assert abs(sol.gamma_upper - ref.gamma_upper) <= GAP
    assert residual_norms(scaled, sol.theta, norm).max() == pytest.approx(sol.gamma_upper, rel=1e-12)
    assert scaled.depths(sol.theta).min() >= 1.0 - 1e-6


@pytest.fixture(scope="module")
def undecided_scene():
    model, px, _ = sfm_model(outlier_scene(7).reconstruction)
    scaled, _ = linf_units(model, px)
    return scaled, minimize_max_residual(scaled, "inf", "bisection", GAP, backend=get_backend("clarabel"))


def test_undecided_levels_are_moved_not_sent_to_clarabel(undecided_scene, monkeypatch):
    """Seed 7, norm inf: fast cannot decide a level just below the optimum (seed 5 until the bracket was closed
    from below early, 2026-12-18); without the support-set certificate the next levels move away from it and
    the bracket closes on fast, with no Clarabel solve."""
    import colmap_linf.estimators.linf as linf

    monkeypatch.setattr(linf, "SUPPORT_SIZES", ())
    scaled, ref = undecided_scene
    sol = minimize_max_residual(scaled, "inf", "bisection", GAP, backend=get_backend("fast"))
    assert 1 <= sol.counts["fast_undecided"] <= 2
    assert [r.backend for r in sol.solves] == ["fast"] * len(sol.solves)
    assert sol.gamma_upper - sol.gamma_lower <= GAP
    assert max(sol.gamma_lower, ref.gamma_lower) <= min(sol.gamma_upper, ref.gamma_upper) + 1e-9


def test_bracket_with_clarabel_fallbacks(undecided_scene, monkeypatch):
    """With no moves allowed (and no support-set certificate), an undecided level goes to Clarabel (the slack LP,
    to optimality): same bracket."""
    import colmap_linf.estimators.linf as linf

    monkeypatch.setattr(linf, "MAX_MOVES", 0)
    monkeypatch.setattr(linf, "SUPPORT_SIZES", ())
    scaled, ref = undecided_scene
    sol = minimize_max_residual(scaled, "inf", "bisection", GAP, backend=get_backend("fast"))
    fallbacks = [r for r in sol.solves if r.backend != "fast"]
    assert sol.counts["fast_undecided"] >= 1 and len(fallbacks) == sol.counts["fast_undecided"]
    assert all(r.backend == "clarabel" and r.status.ok for r in fallbacks)
    assert sol.gamma_upper - sol.gamma_lower <= GAP
    assert max(sol.gamma_lower, ref.gamma_lower) <= min(sol.gamma_upper, ref.gamma_upper) + 1e-9


def test_a_level_fast_leaves_undecided_is_certified_on_its_support_set(undecided_scene):
    """Seed 7: the level fast cannot decide is certified infeasible by the slack LP of the 256 observations with
    the largest errors at the best theta (Clarabel, 1,280 rows instead of 6,000): no level is moved, every slack
    LP of the whole model stays on fast, and the bracket holds the optimum Clarabel's bisection brackets."""
    import colmap_linf.estimators.linf as linf

    scaled, ref = undecided_scene
    sol = minimize_max_residual(scaled, "inf", "bisection", GAP, backend=get_backend("fast"))
    support = [r for r in sol.solves if r.backend != "fast"]
    assert sol.counts["support_certified"] == 1 and sol.counts["fast_undecided"] == 0
    assert len(support) == 1 and support[0].backend == "clarabel" and support[0].status.ok
    assert len(support[0].x) <= scaled.num_variables + linf.SUPPORT_SIZES[0]  # 256 slacks, not 1,200
    assert support[0].status == SolverStatus.OPTIMAL
    assert sol.gamma_upper - sol.gamma_lower <= GAP
    assert max(sol.gamma_lower, ref.gamma_lower) <= min(sol.gamma_upper, ref.gamma_upper) + 1e-9


def test_support_certificate_bounds_the_slack_lp_and_never_certifies_a_feasible_level(undecided_scene):
    """The support LP drops observations: its optimum is a lower bound on the whole slack LP's (both on
    Clarabel). Below the optimum it certifies the level; above it (a level with a witness) it must not."""
    from colmap_linf.estimators.linf import SUPPORT_SIZES, SlackLevels

    scaled, ref = undecided_scene
    levels = SlackLevels(scaled, "inf", 1.0, get_backend("fast"), SolverOptions())
    for gamma in (ref.gamma_lower - 0.01, ref.gamma_lower - 0.2):
        d = levels.support_certificate(gamma, ref.theta)
        assert d.infeasible and d.result.backend == "clarabel"
        assert len(d.result.x) <= scaled.num_variables + SUPPORT_SIZES[0]  # one slack per support observation
        whole = get_backend("clarabel").solve(build_slack_lp(levels.model, gamma * levels.k, None, "inf", 1.0),
                                              SolverOptions()).objective
        assert 1e-7 < d.result.objective <= whole + 1e-8  # a lower bound, up to Clarabel's tolerance
    assert SUPPORT_SIZES[0] < scaled.num_observations
    for gamma in (ref.gamma_upper + 1e-4, ref.gamma_upper + 0.5):
        assert not levels.support_certificate(gamma, ref.theta).infeasible


def test_infeasible_level_is_certified_and_feasible_level_has_a_witness(models, clarabel_brackets):
    scaled = models[2]
    ref = clarabel_brackets["inf"]
    levels = SlackLevels(scaled, "inf", 1.0, get_backend("fast"), SolverOptions())
    for gamma in (0.5 * ref.gamma_lower, ref.gamma_lower - 0.02):
        lp = build_slack_lp(levels.model, gamma * levels.k, None, "inf", 1.0)
        optimum = get_backend("clarabel").solve(lp, SolverOptions()).objective
        # decided on fast by a dual bound: a lower bound on the slack LP's optimum, above the margin
        d = levels.solve(gamma)
        theta, infeasible, res = d.theta, d.infeasible, d.result
        assert res.backend == "fast" and res.status == SolverStatus.ABOVE_TARGET and infeasible
        assert 1e-7 * (1 + res.dual_bound) < res.dual_bound <= optimum * (1 + 1e-7) + 1e-12
        assert res.iterations < get_backend("fast").solve(lp, SolverOptions()).iterations
        # solved to optimality: the same certificate from the optimum
        d = levels.solve(gamma, decide=False)
        theta, infeasible, res = d.theta, d.infeasible, d.result
        assert res.backend == "fast" and res.status.ok and infeasible
        assert res.objective == pytest.approx(optimum, rel=1e-7, abs=2e-8)  # the gap rule: tol (1 + |c.x|)
        assert residual_norms(scaled, theta, "inf").max() > gamma
        # Clarabel's level program agrees: t* > 0 at that level
        prog = build_level_program(scaled, gamma, "inf", 1.0)
        t = solve_program(get_backend("clarabel"), prog, SolverOptions()).x[prog.info["t"]]
        assert t > 1e-6
    gamma = ref.gamma_upper + 0.02
    d = levels.solve(gamma)
    theta, infeasible, res = d.theta, d.infeasible, d.result
    assert res.backend == "fast" and res.status == SolverStatus.BELOW_TARGET and not infeasible
    lp = build_slack_lp(levels.model, gamma * levels.k, None, "inf", 1.0)
    assert res.objective == 0.0 and lp.violation(res.x) <= 0.0  # an exactly feasible point with zero slacks
    assert residual_norms(scaled, theta, "inf").max() <= gamma  # the witness


def test_restrict_keeps_the_structure_for_fast(models):
    model = models[0]
    rng = np.random.default_rng(0)
    mask = rng.random(model.num_observations) < 0.6
    sub, cols = restrict(model, mask)
    theta = rng.normal(size=model.num_variables)
    assert np.allclose(sub.numerators(theta[cols]), model.numerators(theta)[mask], rtol=0, atol=1e-12)
    assert np.allclose(sub.depths(theta[cols]), model.depths(theta)[mask], rtol=0, atol=1e-12)
    # the sub-model's own layout: the touched points and frames, renumbered
    points = np.unique(model.obs_point[mask])
    _, X = model.layout.split(theta, model.fixed_translations)
    _, X_sub = sub.layout.split(theta[cols], sub.fixed_translations)
    assert np.array_equal(X_sub, X[points])
    assert np.array_equal(points[sub.obs_point], model.obs_point[mask])
    sigma = np.full(sub.num_observations, 2e-3)
    lp = build_slack_lp(sub, sigma)
    assert "blocks" in lp.info
    fast = get_backend("fast").solve(lp, SolverOptions())
    ref = get_backend("clarabel").solve(lp, SolverOptions())
    assert fast.backend == "fast" and fast.status.ok
    assert fast.objective == pytest.approx(ref.objective, rel=1e-7, abs=1e-9)  # the README's 1e-7


def test_dk_on_fast_matches_clarabel(models):
    model, px, scaled = models
    sigma = 2.0 / px
    opts = estimators.get("dk").options_type()
    a = estimators.get("dk").estimate(model, sigma, opts, get_backend("fast"), SolverOptions(), px_per_norm=px)
    b = estimators.get("dk").estimate(model, sigma, opts, get_backend("clarabel"), SolverOptions(), px_per_norm=px)
    assert [r.backend for r in a.solves] == ["fast"] * len(a.solves)
    assert np.array_equal(a.outliers, b.outliers) and a.outliers.sum() > 100
    ia, ib = a.info, b.info
    assert max(ia["gamma_lower"], ib["gamma_lower"]) <= min(ia["gamma_upper"], ib["gamma_upper"]) + 1e-9
    assert abs(ia["gamma_upper"] - ib["gamma_upper"]) <= GAP
    inl = ~a.outliers
    assert float(np.max(residual_norms(scaled, a.theta, "inf")[inl])) == pytest.approx(ia["gamma_upper"], rel=1e-9)


def test_olsson_and_sh_support_lps_reach_fast(models):
    """The restricted slack LPs (olsson's rounds, sh's support sets) keep the structure: no fallback."""
    model, px, _ = models
    olsson = estimators.get("olsson")
    res = olsson.estimate(model, 2.0 / px, olsson.options_type(), get_backend("fast"), SolverOptions(), px_per_norm=px)
    ref = olsson.estimate(model, 2.0 / px, olsson.options_type(), get_backend("clarabel"), SolverOptions(),
                          px_per_norm=px)
    assert len(res.solves) >= 2 and [r.backend for r in res.solves] == ["fast"] * len(res.solves)
    assert np.array_equal(res.outliers, ref.outliers)


def test_sh_same_outliers_with_fast_and_clarabel():
    s = make_scene(num_frames=5, num_points=40, noise_px=0.5, outlier_ratio=0.1, outlier_offset_px=20.0, seed=7)
    runs = [cl.clean(s.reconstruction, cl.CleanOptions(sigma=2.0, estimator="sh", solver=solver))
            for solver in ("fast", "clarabel")]
    assert pairs(runs[0].removed) == pairs(runs[1].removed)
    assert runs[0].counts["removed_outliers"] >= len(s.outliers) // 2
    assert runs[0].estimator_info["gamma_upper"] == pytest.approx(runs[1].estimator_info["gamma_upper"], abs=GAP)


@pytest.mark.parametrize("cams, frames, norm", [(2, 4, "inf"), (3, 4, "inf"), (2, 5, "1")])
def test_rig_scale_models_decide_the_levels_on_fast(cams, frames, norm):
    """The rig scale column is the border of fast's Schur system: every level of the bisection is a slack LP
    decided on fast (no Clarabel on the whole LP; a level fast leaves undecided next to gamma* is certified on
    its support set, as the dinosaur's: the power secant of session 12 put one there in the first case, in 13
    programs instead of 20), and the bracket agrees with Clarabel's level programs within the gap."""
    from colmap_linf.colmap_io import scene_from_reconstruction
    from colmap_linf.problem import build_residual_model

    s = make_scene(num_frames=frames, num_points=50, cameras_per_rig=cams, noise_px=0.5, outlier_ratio=0.1,
                   camera_model="OPENCV", seed=5)
    sc = scene_from_reconstruction(s.reconstruction)
    fixed = np.zeros(sc.num_frames, bool)
    fixed[0] = True
    model = build_residual_model(sc, fixed, np.zeros((sc.num_frames, 3)), rig_scale=True)
    assert model.layout.scale_column == model.num_variables - 1
    scaled, _ = linf_units(model, 1.0 / sc.obs_norm_per_px)
    sol = minimize_max_residual(scaled, norm, "bisection", GAP, backend=get_backend("fast"))
    ref = minimize_max_residual(scaled, norm, "bisection", GAP, backend=get_backend("clarabel"))
    whole = scaled.num_variables + scaled.num_observations
    assert all(r.backend == "fast" for r in sol.solves if len(r.x) == whole)
    assert [len(r.x) < whole for r in sol.solves if r.backend != "fast"] == [True] * sol.counts["support_certified"]
    assert sol.counts["certified_infeasible"] > 0 and sol.counts["witness_feasible"] > 0
    assert sol.gamma_upper - sol.gamma_lower <= GAP
    assert max(sol.gamma_lower, ref.gamma_lower) <= min(sol.gamma_upper, ref.gamma_upper) + 1e-9
    assert abs(sol.gamma_upper - ref.gamma_upper) <= GAP
    assert residual_norms(scaled, sol.theta, norm).max() == pytest.approx(sol.gamma_upper, rel=1e-12)


def test_no_level_is_proposed_next_to_an_undecided_one():
    """The secant kept proposing a level fast had left undecided (the dinosaur's dk: the same level three
    times, then Clarabel): a proposal within AWAY_FROM_UNDECIDED gap of one moves STEP_FROM_UNDECIDED gap away,
    above when the bracket has more room there, else below."""
    import colmap_linf.estimators.linf as linf

    search = linf._Search(None, "inf", 1e-3, 1.0, None, None, SolverOptions(), "secant")
    search.gl, search.gu = 0.55522, 0.56005
    search.below = [(0.554726, 2.99e-6), (0.555226, 1.94e-6)]  # the dinosaur's last two certified levels
    search.slack = object()  # a slack-LP search (the secant applies)
    assert abs(search._proposed_level() - 0.5566437) < 1e-4  # the secant's level near gamma*
    search.undecided_levels = [0.5566437]
    level = search.next_level()
    assert abs(level - (0.5566437 + linf.STEP_FROM_UNDECIDED * 1e-3)) < 1e-12  # more room above
    search.gu, search.moved = 0.5569, [0.5566437]  # after the move: midway to gu is next to it, gu too close
    level = search.next_level()
    assert abs(level - (0.5566437 - linf.STEP_FROM_UNDECIDED * 1e-3)) < 1e-12 and search.gl < level


def test_bracket_is_closed_from_below_when_the_secant_puts_the_optimum_at_gamma_upper():
    """The secant's zero is below gamma* (a convex bound); when it is within 1.5 gap of gamma_upper the next
    level is gamma_upper - CLOSE_BELOW gap even though the bracket is wide (before 2026-12-18: the midpoint,
    six more levels on the SIMPLE_RADIAL 45k scene); when that level had a witness, the midpoint once."""
    import colmap_linf.estimators.linf as linf

    search = linf._Search(None, "inf", 1e-3, 1.0, None, None, SolverOptions(), "secant")
    search.slack = object()  # a slack-LP search (the secant applies)
    search.gl, search.gu = 30.2521446, 30.3309  # the 45k scene after its witness at 30.3310088
    search.below = [(29.7761489, 3.46013771e-4), (30.2521446, 4.89124278e-5)]  # root 30.3306
    level = search.next_level()
    assert level == pytest.approx(search.gu - linf.CLOSE_BELOW * 1e-3, abs=1e-12)
    search.closing_missed = True  # that level had a witness
    assert search.next_level() == pytest.approx(0.5 * (search.gl + search.gu), abs=1e-12)


def test_a_closing_level_without_a_certificate_makes_the_next_level_the_midpoint():
    """``feasibility`` records whether the closing level was certified: a witness there makes ``closing_missed``
    true (the next level is the midpoint), a certified level resets it."""
    import colmap_linf.estimators.linf as linf
    from colmap_linf.solvers import SolverResult

    class Levels:  # a slack-LP stand-in: each level's outcome is given (witness or certificate)
        undecided = False

        def __init__(self):
            self.outcome = {}

        def solve(self, gamma, decide=True, clarabel=False):
            infeasible = self.outcome[gamma] == "infeasible"
            res = SolverResult(np.zeros(1), 1e-5 if infeasible else 0.0, SolverStatus.ABOVE_TARGET if infeasible
                               else SolverStatus.BELOW_TARGET, "fast", 5, 0.0, "", dual_bound=1e-6 if infeasible
                               else None)
            return linf.LevelDecision(np.array([gamma]), infeasible, res)

    levels = Levels()
    search = linf._Search(None, "inf", 1e-3, 1.0, levels, None, SolverOptions(), "secant")
    search.max_error = lambda th: float(th[0]) - 1e-6 if levels.outcome[float(th[0])] == "witness" else np.inf
    search.gl, search.gu, search.theta = 30.2521446, 30.3309, np.array([30.3309])
    search.below = [(29.7761489, 3.46013771e-4), (30.2521446, 4.89124278e-5)]
    closing = search.next_level()
    assert closing == pytest.approx(search.gu - linf.CLOSE_BELOW * 1e-3, abs=1e-12) and search.closing == closing
    levels.outcome[closing] = "witness"
    search.feasibility(closing)
    assert search.closing_missed and search.gu < closing
    mid = search.next_level()
    assert mid == pytest.approx(0.5 * (search.gl + search.gu), abs=1e-12)
    levels.outcome[mid] = "infeasible"
    search.feasibility(mid)
    assert not search.closing_missed and search.gl == mid
    assert search.below[-1] == (mid, 1e-6) and mid not in search.tight  # a dual bound 0.1 x the objective: weak


def test_a_level_next_to_two_undecided_ones_goes_to_clarabel_without_a_fast_try():
    """The dinosaur's blind ``linf`` (2026-12-18): fast left 19.3596853 and, 0.45 gap above it, 19.3601353
    undecided; stepping away from the second landed on the first, and fast spent 50 more iterations there
    before Clarabel solved it. Such a level now goes to Clarabel at once (the same decision, fewer iterations)
    when its support set does not certify it."""
    levels = _LevelsStandIn(support_certifies=False)
    search = _search_next_to_two_undecided_levels(levels)
    level = search.next_level()
    assert level == pytest.approx(19.3596853, abs=1e-9)  # moved away from h2, onto h1
    search.feasibility(level)
    assert levels.calls == [("support", level), (level, False, True)]  # Clarabel, to optimality; no fast try
    assert search.gl == level and search.counts["next_to_undecided"] == 1 and search.counts["fast_undecided"] == 2
    assert level in search.tight  # the whole slack LP's optimum: the power secant may use it


def test_a_level_next_to_an_undecided_one_certified_on_its_support_set_needs_no_clarabel_on_the_whole_lp():
    """The same level when its support set certifies it: no fast try and no whole LP on Clarabel."""
    levels = _LevelsStandIn(support_certifies=True)
    search = _search_next_to_two_undecided_levels(levels)
    level = search.next_level()
    search.feasibility(level)
    assert levels.calls == [("support", level)]
    assert search.gl == level and search.counts["support_certified"] == 1
    assert search.counts["next_to_undecided"] == 0 and search.counts["fast_undecided"] == 2
    assert search.below[-1] == (level, 7.8e-7)  # the support LP's optimum: the bound the secant gets
    assert level not in search.tight  # ... a lower bound only (a subset of the observations): no power fit on it


class _LevelsStandIn:
    """A slack-LP stand-in: records each solve; every level is infeasible, as Clarabel found (the dinosaur's)."""

    undecided = False

    def __init__(self, support_certifies: bool):
        self.calls, self.support_certifies = [], support_certifies

    def solve(self, gamma, decide=True, clarabel=False):
        from colmap_linf.estimators.linf import LevelDecision
        from colmap_linf.solvers import SolverResult

        self.calls.append((gamma, decide, clarabel))
        res = SolverResult(np.zeros(1), 9.86e-7, SolverStatus.OPTIMAL, "clarabel" if clarabel else "fast", 43, 0.0, "")
        return LevelDecision(np.zeros(1), True, res)

    def support_certificate(self, gamma, theta):
        from colmap_linf.estimators.linf import LevelDecision
        from colmap_linf.solvers import SolverResult

        self.calls.append(("support", gamma))
        if not self.support_certifies:
            return LevelDecision(theta, False, None)
        return LevelDecision(theta, True, SolverResult(np.zeros(1), 7.8e-7, SolverStatus.OPTIMAL, "clarabel", 23, 0.0,
                                                       ""), subset=True)


def _search_next_to_two_undecided_levels(levels):
    """The dinosaur's search state when its next level lands next to two undecided ones."""
    import colmap_linf.estimators.linf as linf

    search = linf._Search(None, "inf", 1e-3, 1.0, levels, None, SolverOptions(), "secant")
    search.max_error = lambda th: np.inf
    search.gl, search.gu, search.theta = 19.3455476, 19.3605853, np.zeros(1)
    search.below = [(19.1989031, 4.51225818e-5), (19.3455476, 4.07003818e-6)]
    h1 = 19.3596853
    h2 = h1 + linf.STEP_FROM_UNDECIDED * 1e-3
    search.undecided_levels, search.moved, search.counts["fast_undecided"] = [h1, h2], [h2], 2
    return search


def _search_counting_dual_bound_solves(scaled, fast_ipm, monkeypatch):
    """The bisection on fast, and the correction solves of each of its dual-bound tries."""
    tries, real = [], fast_ipm._normal_solver

    def counting(B, D, Ds, *args, **kw):
        fac = real(B, D, Ds, *args, **kw)
        if np.all(Ds == 1.0) and not np.all(D == 1.0):  # the dual bound's: D = y^2, Ds = 1 (the starting point
            # has D = Ds = 1, the IPM's Ds = ys / s)
            tries.append(0)
            solve, k = fac.solve, len(tries) - 1

            def counted(*a):
                tries[k] += 1
                return solve(*a)

            fac.solve = counted
        return fac

    monkeypatch.setattr(fast_ipm, "_normal_solver", counting)
    sol = minimize_max_residual(scaled, "inf", "bisection", GAP, backend=get_backend("fast"))
    monkeypatch.setattr(fast_ipm, "_normal_solver", real)
    return sol, tries


def test_dual_bound_tries_give_up_early_with_the_same_decisions(models, monkeypatch):
    """A dual-bound try stops once a correction leaves ||A_theta'y|| above DUAL_BOUND_GIVE_UP x its target:
    the same levels, decided at the same iterations, with fewer correction solves (measured on this search:
    a give-up at 100 x or 1 x the target costs 1 and 12 more iterations)."""
    from colmap_linf.solvers import fast_ipm

    scaled = models[2]
    sol, tries = _search_counting_dual_bound_solves(scaled, fast_ipm, monkeypatch)
    monkeypatch.setattr(fast_ipm, "DUAL_BOUND_GIVE_UP", np.inf)
    full, full_tries = _search_counting_dual_bound_solves(scaled, fast_ipm, monkeypatch)
    assert [(r.status, r.iterations) for r in sol.solves] == [(r.status, r.iterations) for r in full.solves]
    assert (sol.gamma_lower, sol.gamma_upper) == (full.gamma_lower, full.gamma_upper)
    assert len(tries) == len(full_tries) and sum(tries) < sum(full_tries)


@pytest.mark.parametrize("p", [1.0, 1.3, 2.0, 2.7])
def test_tail_power_recovers_the_power_of_the_slack_optimum(p):
    """Three levels of ``c (gamma* - gamma)^p`` give p back (so the secant on b^(1/p) hits gamma*); a bend beyond
    MAX_POWER (no power fits), a concave or an unordered triple give 1 (the plain secant)."""
    import colmap_linf.estimators.linf as linf

    g = np.array([0.31, 0.47, 0.49])
    pts = list(zip(g, 0.7 * (0.5566 - g) ** p))
    assert linf.tail_power(pts) == pytest.approx(p, abs=1e-6)
    assert linf.tail_power(list(zip(g, (0.5566 - g) ** 4.0))) == 1.0
    assert linf.tail_power(list(zip(g, (0.5566 - g) ** 0.5))) == 1.0
    assert linf.tail_power(list(zip(g, [1.0, 2.0, 0.5]))) == 1.0


def test_power_secant_only_where_the_bounds_are_the_optima():
    """The dinosaur's dk (sigma 0.5 px) after its first three certified levels, whose dual bounds are its slack
    LP's optima to 2%: the secant on b^(1/p), p = 2.24, proposes 0.5581, just above gamma* = 0.5566
    (a witness there; the plain secant's 0.5145 is the first of nine levels creeping up from below). The same
    levels with bounds that were not shown tight (an early-stopped dual bound, a support set) keep the plain
    secant."""
    import colmap_linf.estimators.linf as linf

    below = [(0.312272213, 0.15319873346508395), (0.468408319, 0.01585980453789629),
             (0.486938809, 0.009410084572295023)]
    assert 2.0 < linf.tail_power(below) < 2.5
    search = linf._Search(None, "inf", 1e-3, 1.0, None, None, SolverOptions(), "secant")
    search.slack = object()  # a slack-LP search (the secant applies)
    search.gl, search.gu, search.below = 0.486938809, 0.7, list(below)
    plain = search.next_level()
    assert plain == pytest.approx(0.5144746, abs=1e-6)
    search.tight = {g for g, _ in below[1:]}  # one of the three not tight: still the plain secant
    assert search.next_level() == plain
    search.tight = {g for g, _ in below}
    assert search.next_level() == pytest.approx(0.5581054, abs=1e-6)


def test_dinosaur_dk_closes_its_bracket_in_fewer_programs_with_the_power_secant(data_dir, monkeypatch):
    """The dinosaur's dk, sigma 0.5 px (bench_dinosaur's row, issue 15's target): with the power secant its
    L-inf step takes 9 programs instead of 14 (118-139 fast iterations instead of 291), none on Clarabel (the plain
    secant: 2 on support sets), and both brackets are certified: they overlap and each is within the gap."""
    import colmap_linf.estimators.linf as linf
    from colmap_linf.benchmarks.dinosaur import DINOSAUR_OPTIONS
    from colmap_linf.benchmarks.runner import run_estimator
    from colmap_linf.datasets import vgg

    rec = vgg.import_vgg(vgg.read_dinosaur(data_dir / "vgg_dinosaur"), points="dlt").reconstruction
    runs, default = {}, linf.MAX_POWER
    for power in (default, 1.0):  # MAX_POWER 1: the plain secant
        monkeypatch.setattr(linf, "MAX_POWER", power)
        r = run_estimator(rec, "dk", 0.5, DINOSAUR_OPTIONS.get("dk"), decision="estimator")
        runs[power] = r["result"].report()["components"][0]
    fit, plain = runs[default], runs[1.0]
    assert fit["linf_programs"] < plain["linf_programs"] and fit["clarabel_programs"] == 0, (fit, plain)
    assert fit["fast_iterations"] < plain["fast_iterations"]
    for c in (fit, plain):
        assert c["gamma_upper"] - c["gamma_lower"] <= GAP + 1e-12
    assert max(fit["gamma_lower"], plain["gamma_lower"]) <= min(fit["gamma_upper"], plain["gamma_upper"])


def test_dinosaur_blind_linf_decides_every_level_without_clarabel_on_the_whole_lp(data_dir):
    """The dinosaur, all 16,432 observations (issue 15: no Clarabel fallback there). fast leaves one level just
    below the optimum (its slack LP's optimum is about 1e-6) undecided; the support set certifies it. Clarabel on
    the whole slack LP at the certified lower end agrees: its optimum is above the margin."""
    from colmap_linf.datasets import vgg
    from colmap_linf.estimators.linf import SLACK_MARGIN

    imp = vgg.import_vgg(vgg.read_dinosaur(data_dir / "vgg_dinosaur"), points="dlt")
    model, px, _ = sfm_model(imp.reconstruction)
    scaled, _ = linf_units(model, px)
    sol = minimize_max_residual(scaled, "inf", "bisection", GAP, backend=get_backend("fast"))
    whole = scaled.num_variables + scaled.num_observations
    assert all(r.backend == "fast" for r in sol.solves if len(r.x) == whole)
    assert [len(r.x) < whole for r in sol.solves if r.backend != "fast"] == [True] * sol.counts["support_certified"]
    assert sol.counts["support_certified"] >= 1 and sol.counts["fast_undecided"] == 0
    assert sol.gamma_upper - sol.gamma_lower <= GAP
    assert residual_norms(scaled, sol.theta, "inf").max() == pytest.approx(sol.gamma_upper, rel=1e-12)
    levels = SlackLevels(scaled, "inf", 1.0, get_backend("fast"), SolverOptions())
    lp = build_slack_lp(levels.model, sol.gamma_lower * levels.k, None, "inf", 1.0)
    optimum = get_backend("clarabel").solve(lp, SolverOptions()).objective
    assert optimum > SLACK_MARGIN * 1e-8 * (1 + optimum)
    support = levels.support_certificate(sol.gamma_lower - 0.01, sol.theta)  # a support set's certificate is
    assert support.infeasible and support.subset  # marked as such: its bound is not the whole LP's optimum


# ---------------- Dinkelbach steps on fast (session 10) ----------------

@pytest.fixture(scope="module")
def dinkelbach_start(models):
    """(the scene's model in px, a start theta: its L1 fit at sigma = 0, that theta's max errors per norm)."""
    scaled = models[2]
    theta = solve_program(get_backend("clarabel"), build_slack_lp(scaled, 0.0), SolverOptions()).x[
        : scaled.num_variables]
    return scaled, theta, {norm: float(residual_norms(scaled, theta, norm).max()) for norm in ("inf", "1")}


def _dinkelbach_lp(scaled, theta, gamma, norm, budget_factor=2.0):
    from colmap_linf.problem.feasibility import build_dinkelbach_lp

    ref = scaled.depths(theta)
    return build_dinkelbach_lp(scaled, gamma, ref, 1.0, norm, budget_factor * scaled.num_observations, ref), ref


@pytest.mark.parametrize("norm", ["inf", "1"])
def test_dinkelbach_lp_has_the_level_programs_optimum(dinkelbach_start, norm):
    """The slack-structured Dinkelbach step (exact penalty slacks, t a border column, the depth budget a dense
    row) has the level program's optimum t, and its slacks are 0 there (both on Clarabel)."""
    scaled, theta, gamma = dinkelbach_start
    lp, ref = _dinkelbach_lp(scaled, theta, gamma[norm], norm)
    level = build_level_program(scaled, gamma[norm], norm, 1.0, t_weights=ref,
                                depth_budget=2.0 * scaled.num_observations, reference_depths=ref)
    a = solve_program(get_backend("clarabel"), lp, SolverOptions())
    b = solve_program(get_backend("clarabel"), level, SolverOptions())
    t_a, t_b = a.x[lp.info["t"]], b.x[level.info["t"]]
    assert t_a < -1.0  # the start is far from the optimum: the step improves on it
    assert t_a == pytest.approx(t_b, rel=1e-6)
    assert np.max(np.abs(a.x[lp.info["slack"]])) <= 1e-7


@pytest.mark.parametrize("kernels", ["c", "numba", "numpy"])
@pytest.mark.parametrize("norm", ["inf", "1"])
def test_fast_solves_the_dinkelbach_step_to_clarabels_optimum(dinkelbach_start, monkeypatch, kernels, norm):
    """fast solves the step itself (no fallback), with the compiled kernels, numba's and on the numpy path, to
    Clarabel's optimum; its theta improves on the start. Fails (Clarabel fallback after a dual collapse) when the
    coupling of the border and the dense row is dropped from their 2x2 system (_BorderedSolver)."""
    from colmap_linf.solvers import fast_ipm

    if kernels != "numpy":
        pytest.importorskip("numba" if kernels == "numba" else "colmap_linf._ckernels")
    monkeypatch.setattr(fast_ipm, "KERNELS", kernels)
    scaled, theta, gamma = dinkelbach_start
    lp, _ = _dinkelbach_lp(scaled, theta, gamma[norm], norm)
    ref = solve_program(get_backend("clarabel"), lp, SolverOptions())
    res = solve_program(get_backend("fast"), lp, SolverOptions())
    assert res.backend == "fast" and res.status == SolverStatus.OPTIMAL, res.message
    assert res.objective == pytest.approx(ref.objective, rel=1e-6)
    assert res.x[lp.info["t"]] == pytest.approx(ref.x[lp.info["t"]], rel=1e-6)
    th = res.x[lp.info["model_theta"]]
    assert float(residual_norms(scaled, th, norm).max()) < gamma[norm] - 1.0
    assert scaled.depths(th).min() >= 1.0 - 1e-6


def test_fast_certifies_an_infeasible_dinkelbach_lp(dinkelbach_start):
    """A depth budget below what min depth 1 allows: fast reports INFEASIBLE on its Farkas certificate (the
    border column's objective coefficient taken out of the dual residual), as Clarabel does."""
    scaled, theta, gamma = dinkelbach_start
    ref = scaled.depths(theta)
    budget = 0.5 * float(np.sum(1.0 / ref))  # sum depth / ref >= sum 1 / ref at depths >= 1
    from colmap_linf.problem.feasibility import build_dinkelbach_lp

    lp = build_dinkelbach_lp(scaled, gamma["inf"], ref, 1.0, "inf", budget, ref)
    res = get_backend("fast").solve(lp, SolverOptions())
    assert res.backend == "fast" and res.status == SolverStatus.INFEASIBLE, res.message
    assert get_backend("clarabel").solve(lp, SolverOptions()).status == SolverStatus.INFEASIBLE


def test_fast_without_fallback_returns_its_last_primal_feasible_iterate(dinkelbach_start, monkeypatch):
    """SolverOptions(fallback=False): a solve that stops at its iteration limit returns that status on fast, with
    the last iterate as x once it is primal feasible (never before), instead of going to Clarabel. (The
    best-iterate rule is switched off: one iteration short of convergence its iterate can already be within 100
    x tol, and the solve then ends as ALMOST_OPTIMAL, as it did in a fresh venv.)"""
    from colmap_linf.solvers import fast_ipm

    monkeypatch.setattr(fast_ipm, "ALMOST_FACTOR", 0.0)
    scaled, theta, gamma = dinkelbach_start
    lp, _ = _dinkelbach_lp(scaled, theta, gamma["inf"], "inf")
    full = get_backend("fast").solve(lp, SolverOptions())
    assert full.backend == "fast" and full.status == SolverStatus.OPTIMAL
    cut = {k: get_backend("fast").solve(lp, SolverOptions(max_iterations=k, fallback=False))
           for k in range(2, full.iterations)}
    assert all(r.backend == "fast" and r.status == SolverStatus.ITERATION_LIMIT for r in cut.values())
    assert cut[2].x is None  # far from feasible after 2 iterations
    with_x = [k for k, r in cut.items() if r.x is not None]
    assert with_x and with_x == list(range(with_x[0], full.iterations))  # from the first feasible iterate on
    for k in with_x:
        assert lp.violation(cut[k].x) <= 1e-7 * (1.0 + np.max(np.abs(lp.b_ub)))
    assert cut[full.iterations - 1].objective == pytest.approx(full.objective, rel=1e-3)
    fallback = get_backend("fast").solve(lp, SolverOptions(max_iterations=2))
    assert fallback.backend == "clarabel"


def test_a_decision_on_a_dinkelbach_lp_is_not_made_by_fast(dinkelbach_start):
    """The witness and the dual bound assume an objective on the slacks only: such a decision goes to Clarabel."""
    scaled, theta, gamma = dinkelbach_start
    lp, _ = _dinkelbach_lp(scaled, theta, gamma["inf"], "inf")
    res = get_backend("fast").solve(lp, SolverOptions(objective_target=0.0))
    assert res.backend == "clarabel" and "a decision on an LP with an objective on its border column" in res.message


@pytest.mark.parametrize("norm", ["inf", "1"])
def test_dinkelbach_on_fast_matches_clarabel(models, clarabel_brackets, norm):
    """method="dinkelbach" on fast: its start, its steps and its stall checks all on fast (no Clarabel), and a
    bracket that overlaps Clarabel's, upper ends within the gap."""
    scaled = models[2]
    sol = minimize_max_residual(scaled, norm, "dinkelbach", GAP, backend=get_backend("fast"))
    ref = clarabel_brackets[norm]
    assert [r.backend for r in sol.solves] == ["fast"] * len(sol.solves)
    assert sol.counts["dinkelbach_steps"] >= 2
    if norm == "1":  # its last step next to the optimum is not solved: it ends on its last iterate, no Clarabel
        unsolved = [r for r in sol.solves if not r.status.ok and not r.status.decided]
        assert sol.counts["dinkelbach_unsolved"] == len(unsolved) >= 1
        assert unsolved[0].status == SolverStatus.ITERATION_LIMIT and unsolved[0].x is not None
    assert sol.gamma_upper - sol.gamma_lower <= GAP
    assert max(sol.gamma_lower, ref.gamma_lower) <= min(sol.gamma_upper, ref.gamma_upper) + 1e-9
    assert abs(sol.gamma_upper - ref.gamma_upper) <= GAP
    assert residual_norms(scaled, sol.theta, norm).max() == pytest.approx(sol.gamma_upper, rel=1e-12)


def test_dinkelbach_on_a_rig_model_keeps_clarabels_level_programs():
    """A rig model's scale column is fast's border already: its Dinkelbach programs stay on Clarabel."""
    from colmap_linf.colmap_io import scene_from_reconstruction
    from colmap_linf.problem import build_residual_model

    s = make_scene(num_frames=4, num_points=30, cameras_per_rig=2, noise_px=0.5, outlier_ratio=0.1,
                   camera_model="OPENCV", seed=5)
    sc = scene_from_reconstruction(s.reconstruction)
    fixed = np.zeros(sc.num_frames, bool)
    fixed[0] = True
    model = build_residual_model(sc, fixed, np.zeros((sc.num_frames, 3)), rig_scale=True)
    scaled, _ = linf_units(model, 1.0 / sc.obs_norm_per_px)
    sol = minimize_max_residual(scaled, "inf", "dinkelbach", GAP, backend=get_backend("fast"))
    assert {r.backend for r in sol.solves} == {"clarabel"} and sol.counts == {}
    assert sol.gamma_upper - sol.gamma_lower <= GAP


def test_a_stalled_dinkelbach_step_is_checked_farther_below_gamma_upper_and_away_from_undecided_levels():
    """The check of a stalled step is at gu - CLOSE_BELOW gap (the 45k scene's gu - gap/2 lay within 1e-4 px of
    gamma*, where fast left it undecided), and STEP_FROM_UNDECIDED gap below a level fast left undecided."""
    import colmap_linf.estimators.linf as linf

    search = linf._Search(None, "inf", 1e-3, 1.0, None, None, SolverOptions(), "secant")
    search.gl, search.gu = 0.0, 30.4885783
    assert search.check_level() == pytest.approx(30.4885783 - linf.CLOSE_BELOW * 1e-3, abs=1e-12)
    search.undecided_levels = [30.4885783 - linf.CLOSE_BELOW * 1e-3]
    assert search.check_level() == pytest.approx(search.undecided_levels[0] - linf.STEP_FROM_UNDECIDED * 1e-3,
                                                 abs=1e-12)
    search.gl = 30.4885  # the bracket is narrower than the moves: its midpoint
    assert search.check_level() == pytest.approx(0.5 * (30.4885 + 30.4885783), abs=1e-12)


def test_a_feasible_level_fast_leaves_undecided_gets_a_witness_from_a_dinkelbach_step(models, clarabel_brackets,
                                                                                      monkeypatch):
    """A feasible level that fast leaves undecided (bridge_drone_outdoor: 0.1-0.33 px above gamma*) cannot be
    certified on its support set; the Dinkelbach step at that level from the best theta gives a witness, so the
    level is decided there, not moved and not sent to Clarabel."""
    import colmap_linf.estimators.linf as linf

    scaled = models[2]
    gamma = clarabel_brackets["inf"].gamma_upper + 0.3
    real = linf.SlackLevels.solve

    def undecided(self, g, decide=True, clarabel=False):  # fast leaves every decision undecided
        if decide and not clarabel:
            self.undecided = True
            return linf.LevelDecision(None, False, None)
        return real(self, g, decide, clarabel)

    monkeypatch.setattr(linf.SlackLevels, "solve", undecided)
    search = linf._Search(scaled, "inf", GAP, 1.0, linf.SlackLevels(scaled, "inf", 1.0, get_backend("fast"),
                                                                   SolverOptions()),
                          get_backend("clarabel"), SolverOptions(), "secant")
    search.start(None)
    assert search.gu > gamma
    decision = search.decide(gamma)
    assert decision is not None and not decision.infeasible
    assert float(residual_norms(scaled, decision.theta, "inf").max()) <= gamma
    assert decision.result.backend == "fast"
    assert search.counts["step_witness"] == 1 and search.counts["fast_undecided"] == 0


def test_input_start_is_the_input_in_the_depth_gauge(scene):
    """input_start: the input placement (theta_input) scaled so that its smallest depth is min_depth (the model
    is homogeneous), the same residuals; None when it is unknown, not finite, or a point is behind a camera;
    a model with constants (b, d) keeps it only when its depths are >= min_depth already."""
    from dataclasses import replace

    from colmap_linf.estimators.linf import input_start
    from colmap_linf.problem.residuals import input_theta

    model, _, sc = sfm_model(scene.reconstruction)
    assert input_start(model, 1.0) is None  # unknown
    model.theta_input = input_theta(sc, model, 0)
    for md in (1.0, 0.25):
        th = input_start(model, md)
        assert model.depths(th).min() >= md and model.depths(th).min() == pytest.approx(md, rel=1e-12)
        np.testing.assert_allclose(residual_norms(model, th), residual_norms(model, model.theta_input), rtol=1e-9)
    behind = model.theta_input.copy()
    p = model.layout.point_column[model.obs_point[0]]
    behind[p: p + 3] = -50.0 * behind[p: p + 3]  # the first observation's point through its camera centre
    assert model.depths(behind)[0] < 0 and input_start(replace(model, theta_input=behind), 1.0) is None
    nan = model.theta_input.copy()
    nan[-1] = np.nan
    assert input_start(replace(model, theta_input=nan), 1.0) is None
    with_d = replace(model, d=np.full(model.num_observations, 1e-9))  # not homogeneous: not rescaled
    low = with_d.depths(model.theta_input).min()
    assert np.array_equal(input_start(with_d, 0.5 * low), model.theta_input)
    assert input_start(with_d, 0.5 * low) is not model.theta_input  # a copy
    assert input_start(with_d, 2.0 * low) is None
    # the rounding loop: a plain rescaling leaves the smallest depth an ulp below min_depth for some levels
    low0 = model.depths(model.theta_input).min()
    levels = np.random.default_rng(0).uniform(0.1, 10.0, 300)
    short = [md for md in levels if model.depths(model.theta_input * (md / low0)).min() < md]
    assert short  # the loop is exercised
    for md in levels:
        th = input_start(model, md)
        assert model.depths(th).min() >= md and model.depths(th).min() == pytest.approx(md, rel=1e-12)


@pytest.mark.parametrize("norm", ["inf", "1"])
def test_linf_starts_from_the_input_placement(scene, models, clarabel_brackets, norm):
    """estimate_linf from the input placement the pipeline puts on the model (theta_input): no start program
    (every program a level's slack LP: on fast, or on Clarabel only for a support set), and the same bracket
    as Clarabel's within the gap; without the input, the start program (the slack LP at gamma = 0, solved to
    optimality on fast) is one program more."""
    from dataclasses import replace

    from colmap_linf.estimators.options import LinfOptions
    from colmap_linf.problem.residuals import input_theta

    model, px, sc = sfm_model(scene.reconstruction)
    with_input = replace(model, theta_input=input_theta(sc, model, 0))
    opts = LinfOptions(norm=norm, gap=GAP)
    sigma = np.full(model.num_observations, 1e-3)
    ref = clarabel_brackets[norm]
    warm = estimators.get("linf").estimate(with_input, sigma, opts, get_backend("fast"), SolverOptions(),
                                           px_per_norm=px)
    cold = estimators.get("linf").estimate(model, sigma, opts, get_backend("fast"), SolverOptions(),
                                           px_per_norm=px)
    for res, start in ((warm, 0), (cold, 1)):
        info = res.info
        assert info["programs"] == info["slack_lps"] + start  # the levels' LPs, plus the start program
        whole = model.num_variables + model.num_observations
        assert all(len(r.x) < whole for r in res.solves if r.backend != "fast")  # Clarabel: support sets only
        assert info["gamma_upper"] - info["gamma_lower"] <= GAP
        assert max(info["gamma_lower"], ref.gamma_lower) <= min(info["gamma_upper"], ref.gamma_upper) + 1e-9
    assert cold.solves[0].status == SolverStatus.OPTIMAL and warm.solves[0].status != SolverStatus.OPTIMAL


@pytest.mark.parametrize("fix_cameras, cams", [(False, 1), (True, 1), (False, 2)])
def test_components_carry_the_input_placement(fix_cameras, cams):
    """The pipeline's residual model of a component carries the input placement in its gauge (theta_input):
    the input's residuals and depths (up to the gauge's common scale: none here), for free cameras, fixed
    cameras, and a rig (its scale column at 1)."""
    from colmap_linf.colmap_io import scene_from_reconstruction
    from colmap_linf.estimators.options import LinfOptions
    from colmap_linf.pipeline.component import _gauge

    s = make_scene(num_frames=4, num_points=40, cameras_per_rig=cams, noise_px=0.5, camera_model="OPENCV", seed=2)
    sc = scene_from_reconstruction(s.reconstruction)
    model, _, _ = _gauge(sc, LinfOptions(), fix_cameras)
    assert model.theta_input is not None and len(model.theta_input) == model.num_variables
    r, z = sc.normalized_residuals()
    np.testing.assert_allclose(model.residuals(model.theta_input), r, atol=1e-12)
    np.testing.assert_allclose(model.depths(model.theta_input), z, rtol=1e-12)
    if cams > 1:
        assert model.layout.scale_column >= 0 and model.theta_input[model.layout.scale_column] == 1.0
    # a restricted model (the chunks of points with fixed cameras, dk's inliers) keeps its columns of it
    from colmap_linf.problem.feasibility import restrict

    keep = np.arange(model.num_observations) % 3 != 0
    sub, cols = restrict(model, keep)
    np.testing.assert_allclose(sub.residuals(sub.theta_input), r[keep], atol=1e-12)
    assert np.array_equal(sub.theta_input, model.theta_input[cols])
