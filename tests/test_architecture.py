"""The house plan (docs/architecture.md), checked on the source: imports only run downward.

Every module under ``src/`` is parsed with :mod:`ast` (nothing is imported). Its imports are
every ``import`` and ``from ... import`` statement anywhere in the file (inside functions, under
``if TYPE_CHECKING:`` and in ``try`` blocks included) and every ``importlib.import_module`` or
``__import__`` call with a literal name. An import names the most specific module that exists
(``from propanom_sim import catalog`` is an import of ``propanom_sim.catalog``; ``from
propanom_sim.catalog import CHANNELS`` of ``propanom_sim.catalog``); the ``__init__`` of a
parent package that Python runs on the way is not counted as an import of its own.

Rules:

- no cycle between modules (one names the modules of the loop and the line of each import);
- the packages are floors, ``propanom_sim`` (0) <- ``propanom_detect`` (1) <-
  ``propanom_classify`` (2): no module imports, or names in a string (a task module to preload,
  a lazy import table), a module of a higher floor;
- ``propanom_console`` (the live view) may import every floor, and nothing imports it but
  :data:`CONSOLE_IMPORTERS` (``propanom-pipeline --console`` serves the console with the graph).

And ``pyproject.toml``'s dependencies are exactly the distributions of the third-party modules
``src/`` imports (:data:`SHIPPED_BY`).
"""

from __future__ import annotations

import ast
from dataclasses import dataclass
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"
#: The floors, lowest first.
FLOORS = ("propanom_sim", "propanom_detect", "propanom_classify")
CONSOLE = "propanom_console"
#: The modules that may import the console (its ``--console`` path).
CONSOLE_IMPORTERS = frozenset({"propanom_classify.app.pipeline"})


@dataclass(frozen=True)
class Edge:
    """``source`` imports (or, ``kind="names"``, names in a string) ``target`` at ``line``."""

    source: str
    target: str
    line: int
    kind: str = "imports"

    def __str__(self) -> str:
        return f"{self.source} {self.kind} {self.target} (line {self.line})"


def find_modules(root: Path) -> dict[str, Path]:
    """Dotted module name -> file, for every ``.py`` under ``root`` (packages by ``__init__``)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        parts = list(path.relative_to(root).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts = parts[:-1]
        if parts and all(p.isidentifier() for p in parts):
            out[".".join(parts)] = path
    return out


def _resolve(name: str, modules: dict[str, Path]) -> str | None:
    """The most specific existing module that ``name`` (a module or a name in one) is in."""
    while name and name not in modules:
        name = name.rpartition(".")[0]
    return name or None


def module_edges(name: str, path: Path, modules: dict[str, Path]) -> list[Edge]:
    """Every import of ``path`` (module ``name``) of another module in ``modules``."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found: dict[tuple[str, str], int] = {}
    imported_by_call: set[int] = set()  # string arguments of import calls: imports, not names

    def add(target: str | None, line: int, kind: str = "imports") -> None:
        if target is not None and target != name:
            key = (target, kind)
            found[key] = min(found.get(key, line), line)

    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                add(_resolve(alias.name, modules), node.lineno)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")[: len(package.split(".")) - node.level + 1]
                origin = ".".join([*base, *([node.module] if node.module else [])])
            else:
                origin = node.module or ""
            for alias in node.names:
                add(_resolve(f"{origin}.{alias.name}", modules), node.lineno)
        elif isinstance(node, ast.Call):
            func = node.func
            called = func.attr if isinstance(func, ast.Attribute) else getattr(func, "id", None)
            arg = node.args[0] if node.args else None
            if called in ("import_module", "__import__") and isinstance(arg, ast.Constant):
                if isinstance(arg.value, str):
                    add(_resolve(arg.value, modules), node.lineno)
                    imported_by_call.add(id(arg))
    for node in ast.walk(tree):  # a module named in a string, e.g. in a preload list
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            if node.value in modules and id(node) not in imported_by_call:
                add(node.value, node.lineno, "names")
    return [Edge(name, target, line, kind) for (target, kind), line in sorted(found.items())]


def import_graph(root: Path) -> list[Edge]:
    """Every edge between the modules under ``root``."""
    modules = find_modules(root)
    return [edge for name, path in modules.items() for edge in module_edges(name, path, modules)]


def find_cycles(edges: list[Edge]) -> list[list[Edge]]:
    """One import loop (as its edges, in order) per strongly connected group of modules.

    Only ``imports`` edges count (a module named in a string is not imported by it).
    """
    graph: dict[str, dict[str, Edge]] = {}
    for edge in edges:
        if edge.kind == "imports":
            graph.setdefault(edge.source, {}).setdefault(edge.target, edge)
            graph.setdefault(edge.target, {})
    # Tarjan's strongly connected components, iteratively.
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    groups: list[list[str]] = []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(sorted(graph[root])))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in index:
                    index[child] = low[child] = len(index)
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                low[work[-1][0]] = min(low[work[-1][0]], low[node])
            if low[node] == index[node]:
                group = []
                while True:
                    member = stack.pop()
                    on_stack.discard(member)
                    group.append(member)
                    if member == node:
                        break
                if len(group) > 1:
                    groups.append(sorted(group))
    return [_loop(graph, group) for group in sorted(groups)]


def _loop(graph: dict[str, dict[str, Edge]], group: list[str]) -> list[Edge]:
    """A shortest loop through the first module of a strongly connected ``group``."""
    members, start = set(group), group[0]
    paths: dict[str, list[Edge]] = {start: []}
    frontier = [start]
    while frontier:
        nxt = []
        for node in frontier:
            for child, edge in sorted(graph[node].items()):
                if child == start:
                    return [*paths[node], edge]
                if child in members and child not in paths:
                    paths[child] = [*paths[node], edge]
                    nxt.append(child)
        frontier = nxt
    raise AssertionError(f"no loop through {start} in {group}")  # pragma: no cover


def layer_violations(
    edges: list[Edge],
    floors: tuple[str, ...] = FLOORS,
    console: str = CONSOLE,
    console_importers: frozenset[str] = CONSOLE_IMPORTERS,
) -> list[Edge]:
    """Edges from a floor to a higher one, and imports of the console by anyone not allowed."""
    rank = {package: i for i, package in enumerate(floors)}
    bad = []
    for edge in edges:
        source, target = edge.source.split(".")[0], edge.target.split(".")[0]
        if target == console:
            if source != console and edge.source not in console_importers:
                bad.append(edge)
        elif source in rank and target in rank and rank[target] > rank[source]:
            bad.append(edge)
    return bad


def describe_loop(loop: list[Edge]) -> str:
    names = " -> ".join([loop[0].source, *(e.target for e in loop)])
    return f"{names}: " + "; ".join(f"{e.source} line {e.line}" for e in loop)


# ---------------------------------------------------------------------------- the checks


@pytest.fixture(scope="module")
def edges() -> list[Edge]:
    return import_graph(SRC)


def test_the_source_has_the_modules_it_is_checked_on(edges):
    modules = find_modules(SRC)
    for package in (*FLOORS, CONSOLE):
        assert package in modules
    # the parser sees imports inside functions and under TYPE_CHECKING (known ones)
    assert Edge("propanom_sim.twin.simulate", "propanom_sim.twin.reference", 0) in _unlined(edges)
    assert Edge("propanom_classify.app.pipeline", "propanom_console.node", 0) in _unlined(edges)


def test_no_import_cycle_between_modules(edges):
    loops = find_cycles(edges)
    assert not loops, "import cycles:\n" + "\n".join(describe_loop(loop) for loop in loops)


def test_imports_run_downward_only(edges):
    bad = layer_violations(edges)
    assert not bad, "imports of a higher floor, or of the console:\n" + "\n".join(map(str, bad))


def _unlined(edges: list[Edge]) -> set[Edge]:
    return {Edge(e.source, e.target, 0, e.kind) for e in edges}


# ---------------------------------------------------------------------------- the checker


def _write(root: Path, files: dict[str, str]) -> Path:
    for name, text in files.items():
        path = root / name
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text)
    return root


def test_the_checker_finds_a_cycle_hidden_in_a_function_and_names_it(tmp_path):
    root = _write(
        tmp_path,
        {
            "pkg/__init__.py": "",
            "pkg/a.py": "from pkg import b\n",
            "pkg/b.py": "import os\n\n\ndef f():\n    from . import c\n    return c\n",
            "pkg/c.py": (
                "from typing import TYPE_CHECKING\n\nif TYPE_CHECKING:\n    from pkg.a import X\n"
            ),
            "pkg/d.py": "import pkg.a\nimport pkg.c\n",  # into the loop, not part of it
        },
    )
    edges = import_graph(root)
    assert {(e.source, e.target, e.line) for e in edges} == {
        ("pkg.a", "pkg.b", 1),
        ("pkg.b", "pkg.c", 5),
        ("pkg.c", "pkg.a", 4),
        ("pkg.d", "pkg.a", 1),
        ("pkg.d", "pkg.c", 2),
    }
    loops = find_cycles(edges)
    assert [describe_loop(loop) for loop in loops] == [
        "pkg.a -> pkg.b -> pkg.c -> pkg.a: pkg.a line 1; pkg.b line 5; pkg.c line 4"
    ]
    # broken: no loop left
    (root / "pkg/c.py").write_text("X = 1\n")
    assert find_cycles(import_graph(root)) == []


def test_the_checker_finds_two_separate_loops_and_a_self_import_is_none():
    edges = [
        Edge("m.a", "m.b", 1),
        Edge("m.b", "m.a", 2),
        Edge("m.c", "m.d", 3),
        Edge("m.d", "m.e", 4),
        Edge("m.e", "m.c", 5),
        Edge("m.e", "m.f", 6),
        Edge("m.f", "m.a", 7, kind="names"),  # a string is no import
    ]
    assert [[e.line for e in loop] for loop in find_cycles(edges)] == [[1, 2], [3, 4, 5]]


def test_the_checker_finds_upward_imports_strings_and_console_imports(tmp_path):
    root = _write(
        tmp_path,
        {
            "low/__init__.py": "",
            "low/x.py": 'TASKS = ("high.y",)\n',  # names an upper module
            "mid/__init__.py": "",
            "mid/z.py": "import low.x\n\n\ndef f():\n    import importlib\n"
            '    return importlib.import_module("high.y")\n',
            "high/__init__.py": "",
            "high/y.py": "from low import x\nfrom mid.z import f\nimport view.page\n",
            "high/app.py": "import view.page\n",
            "view/__init__.py": "",
            "view/page.py": "import high.y\nimport low\n",
        },
    )
    bad = layer_violations(
        import_graph(root),
        floors=("low", "mid", "high"),
        console="view",
        console_importers=frozenset({"high.app"}),
    )
    assert sorted(map(str, bad)) == [
        "high.y imports view.page (line 3)",
        "low.x names high.y (line 1)",
        "mid.z imports high.y (line 6)",
    ]


# ---------------------------------------------------------------------------- dependencies

#: Third-party top-level module src/ imports -> the requirement in pyproject.toml that ships it.
SHIPPED_BY = {
    "aiohttp": "aiohttp",
    "builtin_interfaces": "ros-jazzy-builtin-interfaces",
    "dask": "dask",
    "diagnostic_msgs": "ros-jazzy-common-interfaces",
    "distributed": "dask",  # dask[distributed]
    "foxglove": "foxglove-sdk",
    "matplotlib": "matplotlib",
    "mcap": "mcap",
    "numba": "numba",
    "numpy": "numpy",
    "rcl_interfaces": "ros-rcl-interfaces",
    "rclpy": "ros-jazzy-rclpy",
    "rich": "rich",
    "rosbags": "rosbags",
    "rosgraph_msgs": "ros-rosgraph-msgs",
    "ruamel": "ruamel.yaml",
    "scipy": "scipy",
    "sklearn": "scikit-learn",
    "torch": "torch",
    "tqdm": "tqdm",
}
#: Imported, but not a dependency: the interface package built from src/propanom_msgs.
BUILT_HERE = {"propanom_msgs"}


def third_party_imports(root: Path) -> dict[str, str]:
    """Top-level module -> a file importing it, for every import outside the stdlib and src."""
    import sys

    own = {name.split(".")[0] for name in find_modules(root)}
    out: dict[str, str] = {}
    for path in sorted(root.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
                names = [node.module]
            else:
                continue
            for top in (name.split(".")[0] for name in names):
                if top not in sys.stdlib_module_names and top not in own:
                    out.setdefault(top, str(path.relative_to(root)))
    return out


def declared_requirements() -> set[str]:
    import re
    import tomllib

    project = tomllib.loads((SRC.parent / "pyproject.toml").read_text())["project"]
    return {re.split(r"[\s\[<>=~!;]", req, maxsplit=1)[0] for req in project["dependencies"]}


def test_pyproject_declares_exactly_what_src_imports():
    imported = third_party_imports(SRC)
    undeclared = {m: f for m, f in imported.items() if m not in SHIPPED_BY and m not in BUILT_HERE}
    assert not undeclared, f"imported, with no requirement in SHIPPED_BY: {undeclared}"
    unused = set(SHIPPED_BY) - set(imported)
    assert not unused, f"in SHIPPED_BY but imported by nothing in src/: {sorted(unused)}"
    needed = {SHIPPED_BY[m] for m in imported if m in SHIPPED_BY}
    declared = declared_requirements()
    assert declared == needed, (
        f"pyproject.toml declares {sorted(declared - needed)} that src/ does not import and "
        f"misses {sorted(needed - declared)}"
    )


# ------------------------------------------------------------------ rclpy's public API only


def rclpy_node_private_names() -> set[str]:
    """The private attributes rclpy's ``Node`` keeps (``self._name``), from its source."""
    import importlib.util

    spec = importlib.util.find_spec("rclpy")  # a top-level package: found, not imported
    if spec is None or not spec.submodule_search_locations:
        pytest.skip("rclpy is not installed")
    tree = ast.parse((Path(spec.submodule_search_locations[0]) / "node.py").read_text())
    node_class = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "Node")
    return {
        a.attr
        for a in ast.walk(node_class)
        if isinstance(a, ast.Attribute)
        and isinstance(a.value, ast.Name)
        and a.value.id == "self"
        and a.attr.startswith("_")
        and not a.attr.startswith("__")
    }


def private_reaches(root: Path, private: set[str]) -> list[str]:
    """Where ``root``'s modules read or write another object's private state: a name of
    ``private`` that the module does not assign to ``self`` itself, or a private attribute
    set on anything but ``self`` / ``cls``."""
    out = []
    for path in sorted(root.rglob("*.py")):
        tree = ast.parse(path.read_text())
        attributes = [a for a in ast.walk(tree) if isinstance(a, ast.Attribute)]
        own = {
            a.attr
            for a in attributes
            if isinstance(a.ctx, ast.Store)
            and isinstance(a.value, ast.Name)
            and a.value.id == "self"
        }
        where = path.relative_to(root)
        for a in attributes:
            if a.attr in private and a.attr not in own:
                out.append(f"{where} line {a.lineno}: .{a.attr} (rclpy's Node)")
            elif (
                isinstance(a.ctx, ast.Store)
                and a.attr.startswith("_")
                and not (isinstance(a.value, ast.Name) and a.value.id in ("self", "cls"))
            ):
                out.append(f"{where} line {a.lineno}: sets .{a.attr} on another object")
    return out


def test_no_module_reaches_into_rclpy_or_stashes_state_on_a_node():
    private = rclpy_node_private_names()
    assert {"_parameter_overrides", "_parameters"} <= private
    bad = private_reaches(SRC, private)
    assert not bad, "private state reached into:\n" + "\n".join(bad)


def test_the_private_state_check_finds_both_kinds(tmp_path):
    _write(
        tmp_path,
        {
            "a.py": "def f(node):\n    node._parameter_overrides.pop('x')\n",
            "b.py": "def g(node):\n    node._stash = [1]\n",
            "c.py": "class C:\n    def __init__(self):\n        self._parameter_overrides = 1\n"
            "    def h(self):\n        return self._parameter_overrides\n",
        },
    )
    bad = private_reaches(tmp_path, {"_parameter_overrides"})
    assert bad == [
        "a.py line 2: ._parameter_overrides (rclpy's Node)",
        "b.py line 2: sets ._stash on another object",
    ]
