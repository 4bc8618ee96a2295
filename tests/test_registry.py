"""The estimator contract: the registry, its flags and refusals, and the backends' declared capabilities."""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys
from dataclasses import dataclass

import pytest

from colmap_linf import estimators
from colmap_linf.errors import InputError
from colmap_linf.estimators.registry import CliFlag, register

from conftest import ROOT


def test_the_registry_and_its_flags_import_no_numpy():
    """Names and flags (what ``colmap-linf --help`` lists) come without the estimators' modules."""
    probe = ("import sys, json; from colmap_linf import estimators as e; "
             "print(json.dumps([e.names(), [f.flag for f in e.cli_flags()], sorted(sys.modules)]))")
    run = subprocess.run([sys.executable, "-c", probe], capture_output=True, text=True, check=True, timeout=120,
                         cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    names, flags, modules = json.loads(run.stdout.strip().splitlines()[-1])
    assert "sh-prox" in names and "--num-outliers" in flags
    top = {m.split(".")[0] for m in modules}
    assert not {"numpy", "scipy", "click", "pycolmap"} & top
    assert "colmap_linf.estimators.options" in modules and "colmap_linf.estimators.linf" not in modules


@pytest.mark.parametrize("name", estimators.names())
def test_each_function_takes_exactly_what_its_spec_declares(name):
    spec = estimators.get(name)
    params = inspect.signature(spec.function).parameters
    assert list(params)[:5] == ["model", "sigma", "options", "backend", "solver_options"]
    assert ("px_per_norm" in params) == spec.pixel_units
    assert ("context" in params) == spec.needs_context
    assert set(params) <= {"model", "sigma", "options", "backend", "solver_options", "px_per_norm", "context"}
    for f in spec.cli_flags:
        assert f.field in spec.fields


def test_names_and_declarations():
    assert estimators.names() == sorted(["dk", "irlp", "irqp", "kk", "l1", "linf", "olsson", "prox", "sh", "sh-prox"])
    assert [s.name for s in estimators.specs() if s.needs_context] == ["prox", "sh-prox"]
    assert [s.name for s in estimators.specs() if not s.uses_solver] == ["prox", "sh-prox"]
    assert {s.name for s in estimators.specs() if s.pixel_units} == {"linf", "dk", "irlp", "irqp", "sh", "kk"}
    with pytest.raises(InputError, match="unknown estimator 'nosuch'; choose one of dk, irlp"):
        estimators.get("nosuch")


def test_each_flag_once_and_its_users():
    flags = [f.flag for f in estimators.cli_flags()]
    assert len(flags) == len(set(flags))
    assert {"--gap", "--x-step", "--support-tol", "--flag-above-sigma", "--num-outliers"} <= set(flags)
    assert estimators.flag_users("--gap") == ["dk", "kk", "linf", "sh"]
    assert estimators.flag_users("--flag-above-sigma") == ["linf", "prox"]
    # the first declaration gives a shared flag its help
    gap = next(f for f in estimators.cli_flags() if f.flag == "--gap")
    assert gap.help.startswith("L-inf stopping gap") and gap.dest == "est_gap"


def test_options_from_flags_and_the_refusal():
    values = {f.flag: None for f in estimators.cli_flags()}
    assert estimators.options_from_flags("kk", {**values, "--num-outliers": 3, "--gap": 0.1}) == {
        "num_outliers": 3, "gap": 0.1}
    assert estimators.options_from_flags("prox", {**values, "--flag-above-sigma": True}) == {"mark_above_sigma": True}
    with pytest.raises(InputError, match=r"--num-outliers does not apply to estimator 'l1' \(it is used by: kk\)"):
        estimators.options_from_flags("l1", {**values, "--num-outliers": 3})


def test_make_options_shared_fields_aliases_and_refusals():
    opts = estimators.make_options("prox", {"norm": "2", "outlier_factor": None}, {"rho0": 0.01})
    assert type(opts) is estimators.get("prox").options_type and opts.p == "2" and opts.rho0 == 0.01
    opts = estimators.make_options("dk", {"outlier_factor": 0.5, "depth_weighted": True, "norm": None}, {})
    assert (opts.outlier_factor, opts.depth_weighted, opts.norm) == (0.5, True, "inf")
    with pytest.raises(InputError, match=r"outlier_factor \(--outlier-factor\) does not apply to estimator 'linf' "
                                         r"\(it is used by: dk, irlp, irqp, l1\)"):
        estimators.make_options("linf", {"outlier_factor": 0.5}, {})
    with pytest.raises(InputError, match="option 'bogus' does not apply to estimator 'kk' .no estimator uses it."):
        estimators.make_options("kk", {}, {"bogus": 1})


def test_register_refuses_inconsistent_declarations():
    @dataclass
    class Opts:
        gap: int = 1

    with pytest.raises(ValueError, match="registered twice"):
        register("l1", Opts, "l1_slack:estimate_l1")
    with pytest.raises(ValueError, match="not a field"):
        register("x-test", Opts, "l1_slack:estimate_l1", cli_flags=(CliFlag("--foo", "foo", int, "h"),))
    with pytest.raises(ValueError, match="another type"):
        register("x-test", Opts, "l1_slack:estimate_l1", cli_flags=(CliFlag("--gap", "gap", int, "h"),))
    assert "x-test" not in estimators.names()


def test_backends_declare_capabilities():
    from colmap_linf.solvers import BACKENDS, BackendCapabilities

    caps = {name: cls.capabilities for name, cls in BACKENDS.items()}
    assert all(isinstance(c, BackendCapabilities) for c in caps.values())
    assert caps["fast"] == BackendCapabilities(slack_lp_structure=True, objective_target=True, warm_start=True)
    assert caps["clarabel"] == BackendCapabilities(cone_programs=True, threads=True)
    assert caps["highs"] == BackendCapabilities()


def test_slack_levels_follow_the_capability_not_the_name():
    """A backend is asked what it can do: a Clarabel subclass that claims the slack-LP structure gets slack LPs."""
    import numpy as np
    from est_helpers import sfm_model

    from colmap_linf.datasets.synthetic import make_scene
    from colmap_linf.estimators.linf import minimize_max_residual, uses_slack_lp
    from colmap_linf.solvers import BackendCapabilities, ClarabelBackend

    class SlackClarabel(ClarabelBackend):
        capabilities = BackendCapabilities(slack_lp_structure=True, cone_programs=True)

    model, px, _ = sfm_model(make_scene(num_frames=4, num_points=20, noise_px=0.5, seed=2).reconstruction)
    assert uses_slack_lp(model, "inf", SlackClarabel()) and not uses_slack_lp(model, "inf", ClarabelBackend())
    sol = minimize_max_residual(model, "inf", "bisection", 1e-4, backend=SlackClarabel())
    ref = minimize_max_residual(model, "inf", "bisection", 1e-4, backend=ClarabelBackend())
    assert sol.counts["slack_lps"] > 0 and not ref.counts
    assert max(sol.gamma_lower, ref.gamma_lower) <= min(sol.gamma_upper, ref.gamma_upper) + 1e-9
    assert np.isfinite(sol.gamma_upper)
