"""Writes that survive a crash or a power loss: temporary file, fsync, rename, fsync of the directory."""

from __future__ import annotations

import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator


def fsync_path(path: Path) -> None:
    """Flush a file's or a directory's data and metadata to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(directory: Path) -> None:
    """fsync every file below ``directory``, then each directory, deepest first."""
    directory = Path(directory)
    dirs = [directory]
    for path in directory.rglob("*"):
        if path.is_dir():
            dirs.append(path)
        elif path.is_file():
            fsync_path(path)
    for path in sorted(dirs, key=lambda p: len(p.parts), reverse=True):
        fsync_path(path)


@contextmanager
def replace_atomically(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is synced and renamed onto ``path``.

    Readers see the old file or the whole new one, never half of one; after a crash the
    new file is either complete on disk or absent, and a failed write leaves no temporary file.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        fsync_path(tmp)
        os.replace(tmp, path)
        fsync_path(path.parent)
    finally:
        tmp.unlink(missing_ok=True)
