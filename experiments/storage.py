"""How a result reaches the disk, and how it is trusted when it is read back.

Three guarantees, each kept in one place:

Durable, atomic writes (:func:`write_bytes`, :func:`write_text`, :func:`replace`)
    The bytes go to a temporary file in the target's folder, are flushed to the
    disk (``fsync``), renamed over the target, and the folder is flushed too: a
    reader sees the old file or the new one, never part of one, and once the
    call returns a crash or power cut keeps the new one.
One writer per run (:class:`RunLock`)
    A training or validation folder is written under an exclusive lock on
    ``FOLDER.lock`` beside it (``flock``), held for the run's life and released
    by the operating system when the process ends, however it ends. A second
    writer fails at once with the holder's PID, host and start time.
Digests (:func:`stamp`, :func:`verify_file`)
    Every record (``config.json``) holds the SHA-256 of the files it vouches
    for: a validation's ``episodes.csv``, a training run's model files. Every
    command that reads them checks them first and refuses a changed, missing or
    unreadable file with one line that names it. ``python -m experiments
    restamp FOLDER`` writes the digests again after a change made on purpose.

Every failure a user can reach is a :class:`ResultError`, whose message is one
line that says what happened and the way out; the command line prints it
without a traceback.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import errno
import hashlib
import json
import os
import socket
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from algorithms import durable

CONFIG_NAME = "config.json"
DIGESTS_KEY = "digests"
LOCK_SUFFIX = ".lock"


class ResultError(Exception):
    """A failure the user can reach: its message is one line with the way out."""


class ChangedResultError(ResultError):
    """A file differs from the digest its record holds, or the record has none."""


class UnreadableResultError(ResultError):
    """A result or record that cannot be parsed (garbled, truncated, wrong columns)."""


class RunLockedError(ResultError):
    """Another process is writing the same run folder."""


class WriteError(ResultError):
    """A write failed for a reason outside the program (full disk, read-only folder)."""


def shown(path: str | Path) -> str:
    """``path`` as an error message shows it: relative to the working directory where it is inside it."""
    path = Path(path)
    with contextlib.suppress(ValueError, OSError):
        return path.resolve().relative_to(Path.cwd().resolve()).as_posix()
    return path.as_posix()


# -- durable writes -----------------------------------------------------------------------------
_WAY_OUT = {
    errno.ENOSPC: "no space left on the device: free some space, then run the command again",
    errno.EDQUOT: "the disk quota is used up: free some space, then run the command again",
    errno.EROFS: "the file system is read-only: give a writable results folder (--results)",
    errno.EACCES: "permission denied: give a writable results folder (--results)",
    errno.EPERM: "permission denied: give a writable results folder (--results)",
}


@contextlib.contextmanager
def writing(path: str | Path) -> Iterator[None]:
    """Turn the OS errors of writing ``path`` that a user can fix into a one-line :class:`WriteError`."""
    try:
        yield
    except OSError as err:
        if err.errno in _WAY_OUT:
            raise WriteError(f"cannot write {shown(path)}: {_WAY_OUT[err.errno]}") from err
        raise
    except RuntimeError as err:  # torch's zip writer reports a full disk as "unexpected pos"
        if _disk_full(Path(path).parent):
            raise WriteError(f"cannot write {shown(path)}: {_WAY_OUT[errno.ENOSPC]}") from err
        raise


def _disk_full(folder: Path) -> bool:
    try:
        return os.statvfs(folder).f_bavail * os.statvfs(folder).f_frsize < 1 << 20
    except OSError:
        return False


fsync_folder = durable.fsync_folder
temporary = durable.temporary


def replace(tmp: str | Path, path: str | Path) -> Path:
    """Flush the finished ``tmp`` to the disk, rename it over ``path`` and flush the folder."""
    with writing(path):
        return durable.replace(tmp, path)


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically and durably (:mod:`algorithms.durable`)."""
    with writing(path):
        Path(path).parent.mkdir(parents=True, exist_ok=True)
        return durable.write_bytes(path, data)


def save_with(save: Any, path: str | Path) -> Path:
    """``save(tmp)`` (e.g. a model's ``save``, which returns the file it wrote) then :func:`replace` onto ``path``."""
    path = Path(path)
    tmp = temporary(path)
    try:
        with writing(path):
            written = save(tmp)
        replace(written if written is not None else tmp, path)
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink()
    return path


def write_text(path: str | Path, text: str) -> Path:
    """:func:`write_bytes` of ``text`` in UTF-8."""
    return write_bytes(path, text.encode("utf-8"))


def write_csv(path: str | Path, df: Any, float_format: str) -> Path:
    """A DataFrame as CSV (no index), written atomically."""
    return write_text(path, df.to_csv(index=False, float_format=float_format, lineterminator="\n"))


# -- records --------------------------------------------------------------------------------------
def read_record(folder: str | Path, required: bool = False) -> dict[str, Any]:
    """The record (``config.json``) of ``folder``; ``{}`` where there is none, unless ``required``.

    Raises
    ------
    UnreadableResultError
        A record that is not a JSON object (garbled, truncated, empty), or a missing one when ``required``.
    """
    path = Path(folder) / CONFIG_NAME
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        if required:
            raise UnreadableResultError(
                f"{shown(path)} is missing: {shown(folder)} has no record of what made it"
            ) from None
        return {}
    except (OSError, UnicodeDecodeError) as err:
        raise UnreadableResultError(f"{shown(path)} cannot be read ({err})") from None
    try:
        record = json.loads(text)
    except ValueError as err:
        raise UnreadableResultError(
            f"{shown(path)} is not valid JSON ({err}): restore it (git checkout) or redo the run"
        ) from None
    if not isinstance(record, dict):
        raise UnreadableResultError(f"{shown(path)} holds no record (a JSON object); restore it or redo the run")
    return record


def sha256(path: str | Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def digests_of(folder: str | Path, names: Any) -> dict[str, str]:
    """``{name: SHA-256}`` of the files ``names`` (relative to ``folder``, in POSIX form) that exist."""
    folder = Path(folder)
    return {name: sha256(folder / name) for name in sorted(names) if (folder / name).is_file()}


def stamp(record: dict[str, Any], folder: str | Path, names: Any) -> dict[str, Any]:
    """``record`` with the digests of ``names`` in ``folder`` (the files the record vouches for)."""
    return {**record, DIGESTS_KEY: digests_of(folder, names)}


def _record_for(path: Path) -> tuple[Path, str]:
    """The folder whose record vouches for ``path``, and the name it knows the file by."""
    if path.parent.name == "snapshots":  # a training run's kept snapshots
        return path.parent.parent, f"snapshots/{path.name}"
    return path.parent, path.name


def verify_file(path: str | Path, required: bool = True) -> Path:
    """Check ``path`` against the digest its folder's record holds; returns the path.

    ``required=False`` lets a file pass whose folder has no record at all (a
    model file kept outside a run folder); a file whose folder has one is
    always checked.

    Raises
    ------
    ChangedResultError
        The file differs from its digest, or the record holds none for it.
    UnreadableResultError
        The file or the record is missing or cannot be read.
    """
    path = Path(path)
    folder, name = _record_for(path)
    if not path.is_file():
        raise UnreadableResultError(f"{shown(path)} is missing: restore it (git checkout) or redo the run")
    if not required and not (folder / CONFIG_NAME).is_file():
        return path
    record = read_record(folder, required=True)
    recorded = record.get(DIGESTS_KEY, {}).get(name)
    if recorded is None:
        raise ChangedResultError(
            f"{shown(path)}: its record {shown(folder / CONFIG_NAME)} holds no digest of it; if the file is as it "
            f"should be, stamp it: python -m experiments restamp {shown(folder)}"
        )
    now = sha256(path)
    if now != recorded:
        raise ChangedResultError(
            f"{shown(path)} has changed since its record was written (SHA-256 {recorded[:12]}... recorded, "
            f"{now[:12]}... now): restore it (git checkout), or if the change is meant, "
            f"python -m experiments restamp {shown(folder)}"
        )
    return path


# -- one writer per run ---------------------------------------------------------------------------
def lock_path(folder: str | Path) -> Path:
    """The lock file of a run folder: ``FOLDER.lock`` beside it (outside it, so it outlives renames)."""
    folder = Path(folder)
    return folder.with_name(folder.name + LOCK_SUFFIX)


class RunLock:
    """An exclusive, non-blocking lock on a run folder for as long as this object holds it.

    Use it as a context manager. The lock is an ``flock`` on :func:`lock_path`,
    which holds the holder's PID, host, start time and command. The operating
    system releases it when the process ends, even by ``kill -9``; a clean
    release also removes the file.

    Parameters
    ----------
    folder : str or Path
        The run folder.
    what : str
        What writes it, as the error names it ("training run", "validation").
    resumable : bool
        Whether the holder leaves a checkpoint that a later run resumes from
        (a training run): the error's hint says so only then.

    Raises
    ------
    RunLockedError
        On entry, when another process holds the lock.
    """

    def __init__(self, folder: str | Path, what: str = "run", resumable: bool = False) -> None:
        self.folder, self.what, self.resumable = Path(folder), what, resumable
        self.path = lock_path(self.folder)
        self._fd: int | None = None

    def holder(self) -> dict[str, Any]:
        """What the lock file says about its holder (``{}`` if it says nothing readable)."""
        try:
            return json.loads(self.path.read_text())
        except (OSError, ValueError):
            return {}

    def acquire(self) -> RunLock:
        import fcntl

        with writing(self.path):
            self.path.parent.mkdir(parents=True, exist_ok=True)
        while True:
            with writing(self.path):
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                h = self.holder()
                who = f"PID {h.get('pid')} on {h.get('host')} since {h.get('started')}" if h else "another process"
                after = (
                    f" (its checkpoint lets the {self.what} resume)"
                    if self.resumable
                    else f" (the {self.what} then starts again from the beginning)"
                )
                raise RunLockedError(
                    f"{shown(self.folder)} is being written by {who} ({h.get('command', 'a run')}): wait for it "
                    f"to finish, or stop that process first{after}"
                ) from None
            # the file may have been removed by a holder releasing it between our open and our lock
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "started": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "command": " ".join(Path(sys.argv[0]).name if i == 0 else a for i, a in enumerate(sys.argv))[:300],
        }
        os.ftruncate(fd, 0)
        os.write(fd, json.dumps(info).encode())
        self._fd = fd
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        with contextlib.suppress(OSError):
            self.path.unlink()
        os.close(self._fd)  # closing the descriptor releases the flock
        self._fd = None

    def __enter__(self) -> RunLock:
        return self.acquire()

    def __exit__(self, *exc: Any) -> None:
        self.release()


__all__ = [
    "CONFIG_NAME",
    "ChangedResultError",
    "ResultError",
    "RunLock",
    "RunLockedError",
    "UnreadableResultError",
    "WriteError",
    "digests_of",
    "fsync_folder",
    "lock_path",
    "read_record",
    "replace",
    "save_with",
    "sha256",
    "shown",
    "stamp",
    "temporary",
    "verify_file",
    "write_bytes",
    "write_csv",
    "write_text",
    "writing",
]
