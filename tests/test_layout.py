"""The main path reads in short steps: no function on it is longer than 60 lines.

The main path: the pipeline, the command line and the COLMAP adapter, the problem builders, the solvers
(``fast`` and its numba kernels included: every kernel fits in the limit, so none is exempt) and the L1-slack
estimator every other estimator builds on.
"""

from __future__ import annotations

import ast

from conftest import ROOT

MAIN_PATH = ("pipeline", "cli", "colmap_io", "problem", "solvers", "estimators/l1_slack.py")
MAX_LINES = 60


def _files(entry: str):
    path = ROOT / "colmap_linf" / entry
    return [path] if path.suffix == ".py" else sorted(path.rglob("*.py"))


def long_functions(packages=MAIN_PATH, limit: int = MAX_LINES) -> list[str]:
    """``file:function (lines)`` of every function (or method) longer than ``limit`` lines, docstring included;
    ``packages`` are folders or ``.py`` files under ``colmap_linf/``."""
    found = []
    for entry in packages:
        files = _files(entry)
        assert files, f"{entry} names no Python file"
        for path in files:
            for node in ast.walk(ast.parse(path.read_text())):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    n = node.end_lineno - node.lineno + 1
                    if n > limit:
                        found.append(f"{path.relative_to(ROOT)}:{node.name} ({n})")
    return found


def test_no_long_function_on_the_main_path():
    assert long_functions() == []


def test_the_check_sees_a_long_function():
    assert long_functions(("pipeline",), limit=20)  # clean() alone is longer than 20 lines
    assert long_functions(("solvers/fast_ipm.py",), limit=40)  # _ipm is longer than 40 lines
    assert long_functions(("estimators/l1_slack.py",), limit=10)
