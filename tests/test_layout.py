"""The code's shape: data flows one way through the layers, and functions fit on a screen."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "spacepose"
COMMANDS = {"cli", "demo", "evaluate", "predict", "track", "train", "compare", "show_config", "upgrade", "report",
            "export"}
LOWER_LAYERS = ("inference", "tracking", "models", "data", "synthetic", "pose", "metrics", "heatmaps", "geometry",
                "checkpoint")
MAX_FUNCTION_LINES = 80


def _modules(top: str) -> list[Path]:
    path = SRC / top
    return sorted(path.rglob("*.py")) if path.is_dir() else [path.with_suffix(".py")]


def _imported_spacepose_modules(path: Path) -> set[str]:
    """Every ``spacepose.X`` module a file imports, at module level or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.startswith("spacepose"):
            parts = node.module.split(".")
            found.add(parts[1] if len(parts) > 1 else node.names[0].name)
            if len(parts) == 1:
                found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.Import):
            found.update(a.name.split(".")[1] for a in node.names if a.name.startswith("spacepose."))
    return found


@pytest.mark.parametrize("layer", LOWER_LAYERS)
def test_lower_layers_never_import_a_command(layer: str) -> None:
    offenders = {str(p.relative_to(SRC)): sorted(_imported_spacepose_modules(p) & COMMANDS) for p in _modules(layer)}
    assert {k: v for k, v in offenders.items() if v} == {}


def test_no_function_outgrows_a_screen() -> None:
    long = []
    for path in sorted(SRC.rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > MAX_FUNCTION_LINES:
                    long.append(f"{path.relative_to(SRC)}:{node.lineno} {node.name} ({lines} lines)")
    assert long == []
