"""The registries are the only code that tells their names apart (issue 22, item 5): no
comparison (``==``, ``!=``, ``in``, ``not in``) with a literal name of a design objective
outside its registry (`droopdesign.design.objectives`) and the names module, found by walking
every module's syntax tree (a comparison with a constant string, or a tuple, list or set of
them)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import droopdesign
from droopdesign import names

ROOT = Path(droopdesign.__file__).parent

#: name set → the modules allowed to compare with its names.
REGISTRIES = {
    "objective": (set(names.DESIGN_OBJECTIVES), {"names.py", "design/objectives.py"}),
}


def _literals(node: ast.AST) -> list[str]:
    if isinstance(node, ast.Constant) and isinstance(node.value, str):
        return [node.value]
    if isinstance(node, ast.Tuple | ast.List | ast.Set):
        return [s for e in node.elts for s in _literals(e)]
    return []


def _comparisons(tree: ast.AST, wanted: set[str]) -> list[tuple[int, str]]:
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Compare):
            continue
        ops = (ast.Eq, ast.NotEq, ast.In, ast.NotIn)
        if not any(isinstance(op, ops) for op in node.ops):
            continue
        for side in (node.left, *node.comparators):
            hit = [s for s in _literals(side) if s in wanted]
            if hit:
                out.append((node.lineno, hit[0]))
    return out


@pytest.mark.parametrize("kind", sorted(REGISTRIES))
def test_no_name_comparison_outside_its_registry(kind):
    wanted, allowed = REGISTRIES[kind]
    found = []
    for path in sorted(ROOT.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        if rel in allowed:
            continue
        for line, name in _comparisons(ast.parse(path.read_text()), wanted):
            found.append(f"{rel}:{line} compares with the {kind} {name!r}")
    assert not found, "\n".join(found)


def test_the_scan_finds_a_comparison():
    """The scan itself: it finds the comparisons it is meant to forbid."""
    tree = ast.parse('if spec.objective == "place" or x in ("region", "a"):\n    pass\n')
    assert [n for _, n in _comparisons(tree, {"place", "region"})] == ["place", "region"]


def test_the_objective_registry_and_its_facts_agree():
    from droopdesign.design.objectives import OBJECTIVES

    assert tuple(OBJECTIVES) == names.DESIGN_OBJECTIVES == tuple(names.OBJECTIVES)
    for name, obj in OBJECTIVES.items():
        assert obj.name == name and obj.info is names.OBJECTIVES[name]
