"""The package's import graph, read from the source: no import cycle inside ``colmap_linf``; pycolmap in one place.

Every ``import colmap_linf...`` and ``from . / from .. / from colmap_linf... import`` statement of every module is
read from its AST (nothing is imported). A statement adds an edge to the module it names, to each package on the
way that is not an ancestor of the importing module (Python runs that package's ``__init__`` first; an ancestor is
already being initialised), and to every imported name that is itself a submodule. Two graphs are checked:

* module level: the statements at the top of a module (also inside a top-level ``if`` / ``try``), which run when
  the module is imported: a cycle there can break an import outright;
* with the lazy imports: also the statements inside functions and methods. Python survives such a cycle, but it is
  still two modules that need each other (the adapter -> interrupt -> colmap_io cycle of issue 16 was one).

The failure message lists every cycle found (each strongly connected component of the graph).

pycolmap: ``import pycolmap`` stands only in ``colmap_io/native.py``; the accessor it defines, ``get_pycolmap``, is
called only by the adapter package and the adapter-side code that builds or changes reconstructions (``datasets/``,
the COLMAP / GLOMAP baselines and the BA yardstick of ``benchmarks/``); the estimators, the problem, the solvers
and the pipeline work on numpy arrays.
"""

import ast

from conftest import ROOT

PACKAGE = ROOT / "colmap_linf"

# cycles of the lazy graph that another part of the issue-16 restructuring removes; each must still exist (the
# test fails once it is gone, so that the entry is deleted), and no other cycle may appear
PENDING: dict = {}  # cycles allowed while a move is under way (none)


def modules() -> dict[str, tuple[ast.Module, bool]]:
    """dotted name -> (AST, is a package) of every module of colmap_linf."""
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(ROOT).with_suffix("").parts)
        is_package = parts[-1] == "__init__"
        if is_package:
            parts = parts[:-1]
        out[".".join(parts)] = (ast.parse(path.read_text(), str(path)), is_package)
    return out


def _top_level(tree: ast.Module):
    """The statements that run at import: the module body, descending into if / try / with but not into defs."""
    todo = list(tree.body)
    while todo:
        node = todo.pop()
        yield node
        if not isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            todo.extend(n for n in ast.iter_child_nodes(node) if isinstance(n, ast.stmt))
        elif isinstance(node, ast.ClassDef):  # a class body runs at import too
            todo.extend(node.body)


def _named(module: str, is_package: bool, node) -> list[str]:
    """The dotted names an import statement of ``module`` names (the module and the imported names under it)."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    if node.level:
        base = module.split(".") if is_package else module.split(".")[:-1]
        base = base[: len(base) - (node.level - 1)]
    else:
        base = []
    target = ".".join(base + ([node.module] if node.module else []))
    return [target] + [f"{target}.{a.name}" for a in node.names]


def _import_module_target(module: str, is_package: bool, node) -> str | None:
    """The module an ``importlib.import_module(...)`` call names, as far as its text says (None: not such a call).

    The first argument is a string or an f-string; ``{__package__}`` and ``{__name__}`` are read as the
    module's own names, and the name stops at the first other placeholder (``f"{__package__}.{mod}"`` names the
    package, ``f".pipeline.{name}"`` with ``__name__`` as the anchor names ``colmap_linf.pipeline``).
    """
    func = node.func
    if not (isinstance(node, ast.Call) and node.args and
            getattr(func, "attr", getattr(func, "id", None)) == "import_module"):
        return None
    package = module if is_package else module.rpartition(".")[0]
    own = {"__package__": package, "__name__": module}
    arg, text = node.args[0], ""
    for part in (arg.values if isinstance(arg, ast.JoinedStr) else [arg]):
        if isinstance(part, ast.Constant) and isinstance(part.value, str):
            text += part.value
        elif isinstance(part, ast.FormattedValue) and getattr(part.value, "id", None) in own:
            text += own[part.value.id]
        else:
            break
    text = text.rstrip(".")
    if text.startswith("."):  # relative to the package given as the second argument (__name__ or __package__)
        text = (own.get(getattr(node.args[1], "id", None), package) if len(node.args) > 1 else package) + text
    return text or None


def import_graph(lazy: bool) -> dict[str, set[str]]:
    mods = modules()
    graph = {m: set() for m in mods}
    for m, (tree, is_package) in mods.items():
        ancestors = {".".join(m.split(".")[:i]) for i in range(1, m.count(".") + 2)}
        nodes = ast.walk(tree) if lazy else _top_level(tree)
        for node in nodes:
            target = _import_module_target(m, is_package, node) if isinstance(node, ast.Call) else None
            if target is not None:  # importlib.import_module: the longest module its text names
                parts = target.split(".")
                known = [".".join(parts[:i]) for i in range(len(parts), 0, -1) if ".".join(parts[:i]) in mods]
                graph[m] |= {known[0]} - ancestors if known else set()
                continue
            if not isinstance(node, (ast.Import, ast.ImportFrom)):
                continue
            for name in _named(m, is_package, node):
                parts = name.split(".")
                prefixes = {".".join(parts[:i]) for i in range(1, len(parts) + 1)}
                graph[m] |= {p for p in prefixes if p in mods and p not in ancestors}
    return graph


def cycles(graph: dict[str, set[str]]) -> list[frozenset[str]]:
    """The strongly connected components with more than one module (Tarjan, iterative)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            v, children = work[-1]
            w = next(children, None)
            if w is not None:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on_stack.add(w)
                    work.append((w, iter(sorted(graph[w]))))
                elif w in on_stack:
                    low[v] = min(low[v], index[w])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[v])
            if low[v] == index[v]:
                comp = set()
                while True:
                    x = stack.pop()
                    on_stack.discard(x)
                    comp.add(x)
                    if x == v:
                        break
                if len(comp) > 1:
                    found.append(frozenset(comp))
    return found


def _describe(found) -> str:
    return "; ".join(" <-> ".join(sorted(c)) for c in found)


def test_the_graph_is_read():
    graph = import_graph(lazy=True)
    # importlib.import_module with a string the source spells out is an edge too
    assert "colmap_linf.pipeline" in graph["colmap_linf"]
    assert _import_module_target("colmap_linf.estimators.registry", False, ast.parse(
        'importlib.import_module(f"{__package__}.options")').body[0].value) == "colmap_linf.estimators.options"
    assert "colmap_linf.benchmarks" in graph["colmap_linf.cli.bench_cmd"]
    assert "colmap_linf.interrupt" in graph["colmap_linf.colmap_io.adapter"]
    assert "colmap_linf.colmap_io.native" in graph["colmap_linf.colmap_io"]
    assert "colmap_linf.colmap_io.model_view" in graph["colmap_linf.viewer"]
    # a lazy import is in the lazy graph only
    assert "colmap_linf.pipeline.clean" in graph["colmap_linf.cli.clean_cmd"]
    assert "colmap_linf.pipeline.clean" not in import_graph(lazy=False)["colmap_linf.cli.clean_cmd"]


def test_finds_a_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [frozenset("abc")]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_no_cycle_at_module_level():
    found = cycles(import_graph(lazy=False))
    assert not found, f"import cycles at module level: {_describe(found)}"


def test_no_cycle_with_the_lazy_imports():
    found = cycles(import_graph(lazy=True))
    new = [c for c in found if c not in PENDING]
    gone = [c for c in PENDING if c not in found]
    assert not new, f"import cycles (counting imports inside functions): {_describe(found)}"
    assert not gone, f"no longer a cycle, delete it from PENDING: {_describe(gone)}"


def test_the_adapter_does_not_import_the_viewer_or_the_pipeline():
    graph = import_graph(lazy=True)
    adapter = [m for m in graph if m.startswith("colmap_linf.colmap_io")]
    for m in adapter:
        outside = {t for t in graph[m] if not t.startswith("colmap_linf.colmap_io")}
        assert outside <= {"colmap_linf.errors", "colmap_linf.interrupt", "colmap_linf.log", "colmap_linf.progress",
                           "colmap_linf.scene"}, (m, sorted(outside))


# modules that may call get_pycolmap(): the adapter and the adapter-side code (see the module docstring)
PYCOLMAP_USERS = ("colmap_linf.colmap_io", "colmap_linf.datasets", "colmap_linf.benchmarks.baselines",
                  "colmap_linf.benchmarks.ba_timing", "colmap_linf.benchmarks.harness")


def test_pycolmap_is_imported_in_one_place_and_used_by_the_adapter_side_only():
    importers, users = set(), set()
    for m, (tree, _) in modules().items():
        for node in ast.walk(tree):
            if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "pycolmap" for a in node.names):
                importers.add(m)
            if isinstance(node, ast.ImportFrom) and (node.module or "").split(".")[0] == "pycolmap":
                importers.add(m)
            if (isinstance(node, ast.Name) and node.id == "get_pycolmap") or \
                    (isinstance(node, ast.Attribute) and node.attr == "get_pycolmap"):  # colmap_io.get_pycolmap()
                users.add(m)
    assert importers == {"colmap_linf.colmap_io.native"}
    assert "colmap_linf.colmap_io.adapter" in users
    outside = sorted(m for m in users if not m.startswith(PYCOLMAP_USERS))
    assert not outside, outside
