"""The package layering: the core never imports the plugins, and no module of the core imports
itself back through another (no import circles, lazy imports included)."""

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def _imports(path: Path, package: str) -> set[str]:
    """Every gelkit* module a file imports, at any depth of the file (lazy imports count)."""
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
        elif isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        else:
            continue
        out |= {n for n in names if n.split(".")[0] == package}
    return out


def _graph(root: Path, package: str) -> dict[str, set[str]]:
    mods = {}
    for f in root.rglob("*.py"):
        rel = f.relative_to(root.parent).with_suffix("")
        name = ".".join(rel.parts[:-1] if rel.name == "__init__" else rel.parts)
        mods[name] = f
    graph = {}
    for name, f in mods.items():
        deps = set()
        for imp in _imports(f, package):
            while imp and imp not in mods:  # "from gelkit.sweep import run_sweep" -> gelkit.sweep
                imp = imp.rpartition(".")[0]
            if imp and imp != name and not name.startswith(imp + "."):
                deps.add(imp)
        graph[name] = deps
    return graph


def _cycles(graph):
    """Strongly connected components with more than one module (Tarjan)."""
    index, low, stack, on, out, counter = {}, {}, [], set(), [], [0]

    def visit(v):
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in graph.get(v, ()):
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

    for v in graph:
        if v not in index:
            visit(v)
    return out


def test_core_never_imports_the_builtin_plugins():
    for f in (REPO / "gelkit").rglob("*.py"):
        assert not _imports(f, "gelkit_builtins"), f"{f} imports gelkit_builtins"


def test_core_has_no_import_circles():
    assert _cycles(_graph(REPO / "gelkit", "gelkit")) == []


def test_builtin_plugins_have_no_import_circles():
    assert _cycles(_graph(REPO / "plugins" / "gelkit_builtins", "gelkit_builtins")) == []


def test_the_cycle_finder_finds_a_circle():
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]


def test_the_hex_basis_sits_below_geometry_and_the_fe_solver():
    """One home for the Lagrange hexahedron: the geometry generator and the FE solver both use
    ``gelkit_builtins.lagrange``; the geometry never imports the solver, the basis neither."""
    graph = _graph(REPO / "plugins" / "gelkit_builtins", "gelkit_builtins")
    geometry = {m for m in graph if m.startswith("gelkit_builtins.geometry")}
    assert "gelkit_builtins.lagrange" in set().union(*(graph[m] for m in geometry))
    assert "gelkit_builtins.lagrange" in graph["gelkit_builtins.fe.assembly"]
    for m in geometry | {"gelkit_builtins.lagrange"}:
        assert not any(d.startswith("gelkit_builtins.fe") for d in graph[m]), (m, graph[m])
