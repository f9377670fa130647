"""The simulate package imports without a circle: its intra-package import graph is acyclic."""

from __future__ import annotations

import ast
from pathlib import Path

SIM = Path(__file__).resolve().parents[1] / "droopdesign" / "simulate"
PREFIX = "droopdesign.simulate"


def _graph() -> dict[str, set[str]]:
    """Module → the simulate modules it imports (anywhere in its body, lazy imports included)."""
    mods = {p.stem for p in SIM.glob("*.py") if p.stem != "__init__"}
    graph: dict[str, set[str]] = {}
    for name in mods:
        deps: set[str] = set()
        for node in ast.walk(ast.parse((SIM / f"{name}.py").read_text(encoding="utf-8"))):
            if isinstance(node, ast.ImportFrom) and node.module:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                continue
            for t in targets:
                if t.startswith(PREFIX + "."):
                    dep = t[len(PREFIX) + 1 :].split(".")[0]
                    if dep in mods and dep != name:
                        deps.add(dep)
        graph[name] = deps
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


def test_simulate_modules_import_without_a_cycle():
    graph = _graph()
    assert {"integrate", "schedule", "result", "phasor", "emt"} <= set(graph)
    assert _cycle(graph) is None, " → ".join(_cycle(graph))


def test_the_loop_and_the_schedule_know_no_backend():
    graph = _graph()
    for base in ("integrate", "schedule", "result"):
        assert not graph[base] & {"phasor", "emt", "base"}, (base, graph[base])
