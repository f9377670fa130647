"""The folder tree is the architecture: imports between layers run one way only."""

from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parents[1] / "droopdesign"
ORDER = [
    "io",
    "config",
    "network",
    "model",
    "analysis",
    "design",
    "simulate",
    "validate",
    "pipeline",
    "report",
    "api",
    "cli",
]
# design and simulate sit side by side: neither may import the other
RANK = {name: k for k, name in enumerate(ORDER)}
RANK["simulate"] = RANK["design"]


def _layer(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[0] == "droopdesign" and parts[1] in RANK else None


def _imports(path: Path) -> list[str]:
    tree = ast.parse(path.read_text(encoding="utf-8"))
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            out.append(node.module)
    return out


def test_layers_import_downwards_only():
    bad = []
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(PKG)
        if len(rel.parts) < 2 or rel.parts[0] not in RANK:
            continue
        own = rel.parts[0]
        for mod in _imports(path):
            dep = _layer(mod)
            if dep is None or dep == own:
                continue
            if RANK[dep] >= RANK[own]:
                bad.append(f"{rel} imports {mod}")
    assert not bad, bad


def test_cli_holds_no_numerics():
    for path in (PKG / "cli").rglob("*.py"):
        mods = _imports(path)
        assert not any(m.split(".")[0] in ("numpy", "scipy", "casadi", "cvxpy") for m in mods), path
