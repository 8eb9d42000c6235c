"""The code's shape: data flows one way through ranked layers, with no import cycle, and functions
and classes fit on a screen."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src" / "spacepose"

# A package may import its own rank or a lower one, never a higher one (docs/architecture.md).
RANKS = {
    "cli": 5,
    "pipeline": 4, "train": 4, "reports": 4,
    "inference": 3,
    "models": 2, "pose": 2, "tracking": 2, "data": 2, "synthetic": 2, "weights": 2,
    "heatmaps": 1, "metrics": 1,
    "config": 0, "geometry": 0, "atomic": 0, "progress": 0, "resources": 0, "__init__": 0, "__main__": 6,
}
MAX_FUNCTION_LINES = 60
MAX_CLASS_LINES = 200


def _top(path: Path) -> str:
    """The top-level package (or module) a source file belongs to."""
    parts = path.relative_to(SRC).parts
    return parts[0] if len(parts) > 1 else Path(parts[0]).stem


def _imports(path: Path) -> set[str]:
    """The top-level spacepose packages a file imports, at module level or inside functions."""
    found = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] == "spacepose":
            parts = node.module.split(".")
            found.update([parts[1]] if len(parts) > 1 else [a.name for a in node.names])
        elif isinstance(node, ast.Import):
            found.update(a.name.split(".")[1] for a in node.names if a.name.startswith("spacepose."))
    return found


def _sources() -> list[Path]:
    return sorted(SRC.rglob("*.py"))


def test_every_package_has_a_rank() -> None:
    assert sorted({_top(p) for p in _sources()} - set(RANKS)) == []


def test_no_file_imports_a_higher_layer() -> None:
    upward = []
    for path in _sources():
        own = RANKS[_top(path)]
        for imported in sorted(_imports(path)):
            if imported in RANKS and RANKS[imported] > own:
                upward.append(f"{path.relative_to(SRC)} (rank {own}) imports {imported} (rank {RANKS[imported]})")
    assert upward == []


def _package_graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {}
    for path in _sources():
        top = _top(path)
        graph.setdefault(top, set()).update(i for i in _imports(path) if i in RANKS and i != top)
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle between packages, as the path that closes it, or None."""
    state: dict[str, int] = {}

    def visit(node: str, path: list[str]) -> list[str] | None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt] if nxt in path else path + [nxt]
            if state.get(nxt) is None:
                found = visit(nxt, path + [nxt])
                if found:
                    return found
        state[node] = 2
        return None

    for start in sorted(graph):
        if state.get(start) is None:
            found = visit(start, [start])
            if found:
                return found
    return None


def test_no_import_cycle_between_packages() -> None:
    assert _cycle(_package_graph()) is None


def test_the_cycle_finder_finds_a_cycle() -> None:
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def _long_definitions(kind: type, limit: int) -> list[str]:
    long = []
    for path in _sources():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, kind) or (kind is ast.FunctionDef and isinstance(node, ast.AsyncFunctionDef)):
                lines = node.end_lineno - node.lineno + 1
                if lines > limit:
                    long.append(f"{path.relative_to(SRC)}:{node.lineno} {node.name} ({lines} lines)")
    return long


def test_no_function_outgrows_a_screen() -> None:
    assert _long_definitions(ast.FunctionDef, MAX_FUNCTION_LINES) == []


def test_no_class_outgrows_a_few_screens() -> None:
    assert _long_definitions(ast.ClassDef, MAX_CLASS_LINES) == []


@pytest.mark.parametrize("argv", [["--help"], ["evaluate", "--help"], ["track", "--help"], ["generate", "--help"]])
def test_help_imports_no_torch(argv: list[str]) -> None:
    code = ("import sys; from spacepose.cli import main\n"
            "try:\n    main(sys.argv[1:])\nexcept SystemExit:\n    pass\n"
            "assert 'torch' not in sys.modules, 'torch was imported'")
    result = subprocess.run([sys.executable, "-c", code, *argv], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
