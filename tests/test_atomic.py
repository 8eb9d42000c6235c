"""Atomic output: a failed write keeps the old file and leaves no temporary file behind, and files
get the permissions an ordinary open() would give them."""

import os
import stat
from pathlib import Path

import pytest

from spacepose.atomic import (
    FILE_MODE,
    atomic_output,
    atomic_write_bytes,
    atomic_write_text,
)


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


def test_files_get_the_mode_open_would_give_them(tmp_path: Path):
    atomic_write_text(tmp_path / "report.md", "shared")
    (tmp_path / "plain.md").write_text("shared")
    mode = stat.S_IMODE(os.stat(tmp_path / "report.md").st_mode)
    assert mode == FILE_MODE == stat.S_IMODE(os.stat(tmp_path / "plain.md").st_mode)
    assert mode & stat.S_IRGRP or FILE_MODE & stat.S_IRGRP == 0  # group-readable unless the umask says not


def test_a_writer_that_replaces_the_temporary_file_still_gives_the_open_mode(tmp_path: Path):
    path = tmp_path / "model.safetensors"
    with atomic_output(path) as tmp:
        tmp.unlink()  # what a library writing its own file does (safetensors' save_file)
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT, 0o600)
        os.write(fd, b"weights")
        os.close(fd)
    assert stat.S_IMODE(os.stat(path).st_mode) == FILE_MODE and path.read_bytes() == b"weights"
