"""The ``colmap_linf.cli`` package: its import graph, the option builder, the error mapping, the one summary."""

from __future__ import annotations

import ast
import signal
from pathlib import Path

import click
import pytest

from colmap_linf import interrupt
from colmap_linf.cli import cli
from colmap_linf.cli.errors import exit_status, one_line_errors
from colmap_linf.cli.options import build_clean_options
from colmap_linf.cli.output import clean_summary
from colmap_linf.errors import InputError
from colmap_linf.pipeline.clean import clean
from colmap_linf.pipeline.options import CleanOptions

from conftest import ROOT

PACKAGE = ROOT / "colmap_linf"


def is_module(name: str) -> bool:
    """``name`` (colmap_linf.x.y) is a module or package file of this checkout."""
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def imported_modules(path: Path, package: str) -> set[str]:
    """The colmap_linf modules ``path`` (a module of ``package``) imports: ``from P import n`` imports the
    module ``P.n`` if there is one, else (a name defined in ``P``) ``P`` itself."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            parts = package.split(".")
            stem = ".".join(parts[:len(parts) - node.level + 1] + ([node.module] if node.module else [])) \
                if node.level else node.module
            out |= {f"{stem}.{a.name}" if is_module(f"{stem}.{a.name}") else stem for a in node.names}
    return {m for m in out if m.startswith("colmap_linf")}


def test_commands_do_not_import_the_group_and_the_library_not_the_cli():
    """The command modules import their siblings, never ``colmap_linf.cli`` itself (no cycle through the
    package); no library module imports the command line."""
    for path in sorted((PACKAGE / "cli").glob("*.py")):
        if path.name in ("__init__.py", "__main__.py"):
            continue
        mods = imported_modules(path, "colmap_linf.cli")
        assert "colmap_linf.cli" not in mods, path.name
    for path in sorted(PACKAGE.rglob("*.py")):
        if "cli" in path.relative_to(PACKAGE).parts[:1]:
            continue
        package = ".".join(("colmap_linf", *path.relative_to(PACKAGE).parent.parts))
        mods = imported_modules(path, package)
        assert not {m for m in mods if m == "colmap_linf.cli" or m.startswith("colmap_linf.cli.")}, path


def test_every_command_is_registered():
    assert sorted(cli.commands) == ["bench", "clean", "clean-many", "clean-partitioned", "inspect", "view"]


def parsed(*args: str) -> dict:
    """The keywords click passes to ``clean`` for ``args`` (the command does not run)."""
    ctx = cli.commands["clean"].make_context("clean", ["MODEL", "-o", "OUT", *args])
    return {k: v for k, v in ctx.params.items()
            if k not in ("model_dir", "out_dir", "report", "fmt", "plots_dir", "ply_dir", "as_json")}


def test_build_clean_options_in_one_go():
    default = build_clean_options(**parsed())
    assert default.solver == CleanOptions().solver and not default.refine
    opts = build_clean_options(**parsed("--refine-intrinsics", "--solver", "highs", "--max-memory", "8G",
                                        "--estimator", "kk", "--num-outliers", "3", "--sigma", "2", "-v"))
    assert (opts.refine, opts.refine_intrinsics, opts.solver, opts.max_memory) == (True, True, "highs", "8G")
    assert opts.estimator_options == {"num_outliers": 3} and opts.sigma == 2.0 and not opts.quiet_colmap
    with pytest.raises(InputError, match="--num-outliers does not apply to estimator 'l1'"):
        build_clean_options(**parsed("--num-outliers", "3"))
    with pytest.raises(InputError, match="--time-limit does not apply to estimator 'prox'"):
        build_clean_options(**parsed("--estimator", "prox", "--time-limit", "5"))


def test_the_executor_is_not_an_option():
    # the runtime resource is an argument of clean / clean_model / clean_partitioned, not configuration
    import inspect

    from colmap_linf.pipeline import clean, partition

    assert "executor" not in CleanOptions.__dataclass_fields__
    for fn in (clean.clean, clean.clean_model, partition.clean_partitioned, partition.clean_partitioned_model):
        assert "executor" in inspect.signature(fn).parameters


def test_one_line_errors(monkeypatch):
    interrupt.reset()
    with pytest.raises(click.ClickException, match="^bad input$"), one_line_errors(writes=False):
        raise InputError("bad input")
    with pytest.raises(click.ClickException, match=r"^out of memory: nothing was written; lower --max-memory"), \
            one_line_errors(bugs=True):
        raise MemoryError
    with pytest.raises(click.ClickException, match=r"^internal error \(ZeroDivisionError: boom\); nothing"), \
            one_line_errors(bugs=True):
        raise ZeroDivisionError("boom")
    for kw in ({}, {"bugs": True, "verbose": True}):  # a bug keeps its traceback without bugs=, or with -v
        with pytest.raises(ZeroDivisionError), one_line_errors(**kw):
            raise ZeroDivisionError("boom")
    with pytest.raises(KeyboardInterrupt), one_line_errors(writes=False):  # click's own "Aborted!"
        raise KeyboardInterrupt
    with pytest.raises(SystemExit) as stop, one_line_errors():
        raise KeyboardInterrupt
    assert stop.value.code == 128 + signal.SIGINT
    assert [exit_status(c) for c in (None, 0, 1, 130, 256 + 2)] == [0, 0, 1, 130, 2]


def test_the_one_summary(tiny_result):
    s = clean_summary(tiny_result, "clean-partitioned")
    assert s.title == "colmap-linf clean-partitioned"
    assert [r[0] for r in s.rows] == ["observations", "3D points", "reproj. error median px",
                                      "reproj. error p95 px", "reproj. error max px", "behind camera"]
    c = tiny_result.counts
    assert s.rows[0][1:] == (str(c["observations_before"]), str(c["observations_after"]))
    assert s.lines[0] == tiny_result.removal_line() and s.lines[-1].startswith("seconds: ")


@pytest.fixture(scope="module")
def tiny_result():
    from colmap_linf.datasets.synthetic import make_scene

    scene = make_scene(num_frames=5, num_points=60, outlier_ratio=0.1, seed=3)
    return clean(scene.reconstruction, CleanOptions(sigma=2.0))
