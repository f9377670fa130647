"""The package imports without a circle: its module import graph (lazy imports included) is
acyclic, and the simulate package's shared loop knows no backend."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "droopdesign"


def _modules() -> dict[str, Path]:
    """Dotted module name → file (a package is its ``__init__``)."""
    out = {}
    for p in PKG.rglob("*.py"):
        parts = ("droopdesign", *p.relative_to(PKG).with_suffix("").parts)
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _graph(prefix: str = "droopdesign") -> dict[str, set[str]]:
    """Module → the modules under `prefix` it imports (anywhere in its body); ``from pkg
    import name`` is an edge to the submodule ``pkg.name`` where there is one, else to
    ``pkg``. Names are relative to `prefix`."""
    mods = _modules()
    graph: dict[str, set[str]] = {}
    for name, path in mods.items():
        if not name.startswith(prefix + ".") and name != prefix:
            continue
        deps: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                for a in node.names:
                    full = f"{node.module}.{a.name}"
                    deps.add(full if full in mods else node.module)
            elif isinstance(node, ast.Import):
                deps.update(a.name for a in node.names)
        deps = {d for d in deps if d in mods and d.startswith(prefix + ".") and d != name}
        cut = len(prefix) + 1
        graph[name[cut:] if name != prefix else ""] = {d[cut:] for d in deps}
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle of `graph` as a list of modules, or None (depth-first search)."""
    state: dict[str, int] = {}  # 1: on the stack, 2: done
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for dep in sorted(graph[node]):
            if state.get(dep) == 1:
                return stack[stack.index(dep) :] + [dep]
            if dep not in state and (found := visit(dep)):
                return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (found := visit(node)):
            return found
    return None


def test_the_cycle_finder_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_the_package_imports_without_a_cycle():
    graph = _graph()
    assert {"names", "model.levels", "simulate.integrate", "pipeline.sweep.run"} <= set(graph)
    assert _cycle(graph) is None, " → ".join(_cycle(graph))


def test_simulate_modules_import_without_a_cycle():
    graph = _graph("droopdesign.simulate")
    assert {"integrate", "schedule", "result", "phasor", "emt"} <= set(graph)
    assert _cycle(graph) is None, " → ".join(_cycle(graph))


def test_the_loop_and_the_schedule_know_no_backend():
    graph = _graph("droopdesign.simulate")
    for base in ("integrate", "schedule", "result"):
        assert not graph[base] & {"phasor", "emt", "base"}, (base, graph[base])
