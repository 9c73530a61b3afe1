"""Writes that survive a crash or a power loss: temporary file, fsync, rename, fsync of the directory."""

from __future__ import annotations

import contextlib
import os
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

from rlihf_cli.faults import crash_point


def fsync_path(path: Path) -> None:
    """Flush a file's data, or a directory's entries, to the disk."""
    fd = os.open(path, os.O_RDONLY | (os.O_DIRECTORY if Path(path).is_dir() else 0))
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def fsync_tree(directory: Path) -> None:
    """fsync every file and directory below ``directory``, and ``directory`` itself, last."""
    for dirpath, _, filenames in os.walk(directory, topdown=False):
        for name in filenames:
            fsync_path(Path(dirpath) / name)
        fsync_path(Path(dirpath))


def delete_tree(path: Path, crash_point_name: str | None = None) -> None:
    """Delete a file or directory tree bottom-up; what another process deleted first is fine.

    ``crash_point_name`` is passed after each deleted file, for crash tests.
    """
    path = Path(path)
    if not path.is_dir() or path.is_symlink():
        path.unlink(missing_ok=True)
        return
    for dirpath, dirnames, filenames in os.walk(path, topdown=False):
        for name in filenames:
            with contextlib.suppress(FileNotFoundError):
                os.unlink(os.path.join(dirpath, name))
            if crash_point_name:
                crash_point(crash_point_name)
        for name in dirnames:
            sub = os.path.join(dirpath, name)
            with contextlib.suppress(FileNotFoundError):
                os.unlink(sub) if os.path.islink(sub) else os.rmdir(sub)
    with contextlib.suppress(FileNotFoundError):
        os.rmdir(path)


@contextmanager
def replace_atomically(path: Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success it is renamed onto ``path``.

    Readers see the old file or the whole new one, never half of one, also after a power
    loss (the file is synced before the rename, its directory after); a crash leaves at
    most a stray temporary file, which is removed if the write raised.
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
