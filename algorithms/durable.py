"""Durable, atomic file writes: what checkpoints (:mod:`algorithms.checkpoint`) and results (:mod:`experiments.storage`) share.

A file is written under a temporary name in its folder, flushed to the disk (``fsync``), renamed
over its target, and the folder is flushed too: a reader sees the old file or the new one, never
part of one, and once a call returns a crash or power cut keeps the new one.

Examples
--------
>>> import pathlib, tempfile
>>> path = pathlib.Path(tempfile.mkdtemp()) / "note.txt"
>>> write_bytes(path, b"kept").read_bytes()
b'kept'
>>> sorted(p.name for p in path.parent.iterdir())
['note.txt']
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path


def fsync_folder(folder: str | Path) -> None:
    """Flush ``folder``'s entries (a rename in it) to the disk; a no-op where folders cannot be opened."""
    with contextlib.suppress(OSError):
        fd = os.open(folder, os.O_RDONLY)
        try:
            os.fsync(fd)
        finally:
            os.close(fd)


def temporary(path: str | Path) -> Path:
    """A temporary name beside ``path`` for writing it atomically (unique to this process)."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp")


def fsync_file(path: str | Path) -> None:
    """Flush a finished file's bytes to the disk."""
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def replace(tmp: str | Path, path: str | Path) -> Path:
    """Flush the finished ``tmp`` to the disk, rename it over ``path`` and flush the folder."""
    fsync_file(tmp)
    os.replace(tmp, path)
    fsync_folder(Path(path).parent)
    return Path(path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and durably (module docstring); the temporary file never stays."""
    path = Path(path)
    tmp = temporary(path)
    try:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
        fsync_folder(path.parent)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
    return path


__all__ = ["fsync_file", "fsync_folder", "replace", "temporary", "write_bytes"]
