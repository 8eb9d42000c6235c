"""Atomic output: a failed write keeps the old file and leaves no temporary file behind."""

from pathlib import Path

import pytest

from spacepose.atomic import atomic_output, atomic_write_bytes, atomic_write_text


def test_write_replaces_whole_file(tmp_path: Path):
    path = tmp_path / "sub" / "report.md"
    atomic_write_text(path, "first")
    atomic_write_bytes(path, b"second", durable=False)
    assert path.read_text() == "second"
    assert [p.name for p in path.parent.iterdir()] == ["report.md"]


def test_failure_keeps_the_old_file(tmp_path: Path):
    path = tmp_path / "metrics.json"
    atomic_write_text(path, "old")
    with pytest.raises(RuntimeError):
        with atomic_output(path) as tmp:
            tmp.write_text("half of a new fi")
            raise RuntimeError("killed mid-write")
    assert path.read_text() == "old"
    assert [p.name for p in tmp_path.iterdir()] == ["metrics.json"]
    with pytest.raises(TypeError):
        atomic_write_text(path, 42)  # type: ignore[arg-type]
    assert path.read_text() == "old"
