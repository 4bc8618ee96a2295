"""The main path reads in short steps: no function in pipeline/, cli/ or colmap_io/ is longer than 60 lines."""

from __future__ import annotations

import ast

from conftest import ROOT

MAIN_PATH = ("pipeline", "cli", "colmap_io")
MAX_LINES = 60


def long_functions(packages=MAIN_PATH, limit: int = MAX_LINES) -> list[str]:
    """``file:function (lines)`` of every function (or method) longer than ``limit`` lines, docstring included."""
    found = []
    for pkg in packages:
        for path in sorted((ROOT / "colmap_linf" / pkg).rglob("*.py")):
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
