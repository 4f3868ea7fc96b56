"""No import cycles between the package's modules (issue 18 item 8): every import counts, at
module level or inside a function, as import-linter's graph (grimp) sees it. The layer and
acyclic-siblings contracts of .importlinter are checked by test_architecture."""

from __future__ import annotations

import sys

import pytest

# (imported in the tests: the ROS venv has no grimp, and its launch_testing plugin imports
# every test module; the pip job has it with import-linter, which test_architecture requires)


def cycles(graph) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in graph.find_modules_directly_imported_by(v):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    sys.setrecursionlimit(max(sys.getrecursionlimit(), 10_000))
    for v in sorted(graph.modules):
        if v not in index:
            visit(v)
    return out


def test_no_module_imports_itself_through_others():
    grimp = pytest.importorskip("grimp")
    assert cycles(grimp.build_graph("vshp_ros")) == []


def test_the_check_finds_a_cycle():
    grimp = pytest.importorskip("grimp")
    graph = grimp.ImportGraph()
    for a, b in (("p.a", "p.b"), ("p.b", "p.c"), ("p.c", "p.a"), ("p.c", "p.d")):
        graph.add_import(importer=a, imported=b)
    assert cycles(graph) == [["p.a", "p.b", "p.c"]]
