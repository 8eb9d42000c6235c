"""Atomic file output: readers see the old file or the whole new one, never a half-written file.

Everything spacepose writes for users (datasets, checkpoints, reports) goes through here: the data go
to a temporary file in the target's folder (same file system), are flushed to disk, then
``os.replace`` puts them in place. On any error the temporary file is removed and the old file kept.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import tempfile
from pathlib import Path
from typing import Iterator

# tempfile.mkstemp creates files readable by their owner only (0600); a file spacepose writes must
# get the mode an ordinary open() would give it (0666 less the umask), or a collaborator's account
# cannot read a shared run folder. The umask can only be read by setting it, so it is read once, at
# import (single-threaded), and put back at once.
_UMASK = os.umask(0)
os.umask(_UMASK)
FILE_MODE = 0o666 & ~_UMASK


@contextlib.contextmanager
def atomic_output(path: Path | str, durable: bool = True) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on a clean exit it replaces ``path``.

    ``durable`` flushes the data to disk before the rename (checkpoints, reports); bulk outputs
    whose completeness another file marks (the generator's frames, dataset.json written last) skip it.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        os.fchmod(fd, FILE_MODE)
    finally:
        os.close(fd)
    try:
        yield Path(tmp)
        os.chmod(tmp, FILE_MODE)  # again: a writer may have replaced the file (safetensors does)
        if durable:
            with open(tmp, "rb+") as handle:  # the data reach the disk before the rename does
                os.fsync(handle.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def atomic_write_bytes(path: Path | str, data: bytes, durable: bool = True) -> None:
    """Write ``data`` to ``path`` atomically."""
    with atomic_output(path, durable) as tmp:
        tmp.write_bytes(data)


def atomic_write_text(path: Path | str, text: str) -> None:
    """Write ``text`` (UTF-8, newlines as given) to ``path`` atomically."""
    if not isinstance(text, str):
        raise TypeError(f"atomic_write_text needs a str, got {type(text).__name__}")
    atomic_write_bytes(path, text.encode("utf-8"))


def file_sha256(path: Path | str) -> str:
    """The SHA-256 of a file's bytes (hex), read in 1 MiB blocks."""
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()
