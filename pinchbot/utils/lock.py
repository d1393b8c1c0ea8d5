"""One writer at a time: an exclusive OS lock on every folder a command writes.

``with hold(path):`` (or ``lock = FolderLock(path).acquire()`` ... ``lock.release()``) takes an
exclusive ``fcntl.flock`` on the hidden sibling file ``.lock.NAME`` of the folder ``path`` (a sibling,
not a file inside, so the lock outlives ``--overwrite`` moving the folder aside and replacing it).
The kernel drops the lock when the holder dies, however it dies (SIGKILL included): a lock is never
stale. A second writer, in another process, gets a :class:`FolderBusyError` at once (one line naming
the folder and the holder's PID, which the holder writes into the lock file); it never waits and it
never touches the folder. Within one process the lock is re-entrant (a command that writes a folder
through two layers takes it twice). Readers ask :func:`holder` whether a folder is being written.

The lock file is removed on release (while still held, and a writer that locked a file removed
meanwhile tries again), so nothing is left beside a finished folder.
"""

from __future__ import annotations

import contextlib
import fcntl
import os
import time
from pathlib import Path

LOCK_PREFIX = ".lock."  # not ".NAME...": that is the pattern of a folder's temporaries (utils.io)


class FolderBusyError(ValueError):
    """Another process is writing the folder (a ValueError: the CLI prints it as one line, exit 2)."""


def lock_path(folder: str | Path) -> Path:
    """The lock file of ``folder``: its hidden sibling ``.lock.NAME``."""
    folder = Path(folder)
    return folder.parent / f"{LOCK_PREFIX}{folder.name}"


def is_lock_file(name: str) -> bool:
    """Whether a file name is one of these lock files (``.lock.NAME``)."""
    return name.startswith(LOCK_PREFIX)


def _key(folder: Path) -> str:
    return os.path.join(os.path.realpath(folder.parent), folder.name)


# Locks this process holds: key -> [fd, count, owner pid] (a forked child inherits the dict, not the lock's
# ownership: it never removes the lock file of its parent).
_HELD: dict[str, list] = {}


def _try_lock(fd: int) -> bool:
    # A reader's shared lock (``holder``) lasts microseconds: try a few times before calling it a writer.
    for attempt in range(5):
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            time.sleep(0.01 * (attempt + 1))
    return False


def _read_pid(path: Path) -> str:
    try:
        text = path.read_text().strip()
    except OSError:
        return "unknown"
    return text if text.isdigit() else "unknown"


class FolderLock:
    """The exclusive lock of one folder (module docstring); ``what`` names it in the error."""

    def __init__(self, folder: str | Path, what: str = ""):
        self.folder = Path(folder)
        self.path = lock_path(self.folder)
        self.what = what
        self._key = _key(self.folder) if self.folder.parent.exists() else None
        self.held = False

    def acquire(self) -> FolderLock:
        if self.held:
            return self
        try:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            os.close(os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644))
        except OSError as e:  # name the folder, not its lock file
            raise type(e)(
                e.errno, f"cannot create {self.folder.name} here ({e.strerror})", str(self.path.parent)
            ) from None
        self._key = _key(self.folder)
        entry = _HELD.get(self._key)
        if entry is not None and entry[2] == os.getpid():
            entry[1] += 1
            self.held = True
            return self
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
            if not _try_lock(fd):
                os.close(fd)
                what = f"{self.what} " if self.what else ""
                raise FolderBusyError(
                    f"{what}{self.folder} is being written by another pinchbot process (PID "
                    f"{_read_pid(self.path)}); wait for it to finish, or stop it, then run this again"
                ) from None
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(self.path))
            except FileNotFoundError:
                same = False
            if same:
                break
            os.close(fd)  # the previous holder removed this file as we locked it: lock the new one
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        _HELD[self._key] = [fd, 1, os.getpid()]
        self.held = True
        return self

    def release(self) -> None:
        if not self.held:
            return
        self.held = False
        entry = _HELD.get(self._key)
        if entry is None:
            return
        entry[1] -= 1
        if entry[1] > 0:
            return
        del _HELD[self._key]
        fd, _, owner = entry
        if owner == os.getpid():
            with contextlib.suppress(FileNotFoundError):
                os.unlink(self.path)  # still held: a waiting writer sees the file gone and retries
        os.close(fd)

    def __enter__(self) -> FolderLock:
        return self.acquire()

    def __exit__(self, *exc) -> bool:
        self.release()
        return False

    def __del__(self):
        with contextlib.suppress(Exception):
            self.release()


def hold(folder: str | Path, what: str = "") -> FolderLock:
    """``with hold(folder):`` — the folder's exclusive lock for the block (module docstring)."""
    return FolderLock(folder, what)


def holder(folder: str | Path) -> int | None:
    """The PID of the process writing ``folder`` now (this one's included), or None when none is."""
    folder = Path(folder)
    path = lock_path(folder)
    if not path.exists():
        return None
    if folder.parent.exists():
        entry = _HELD.get(_key(folder))
        if entry is not None and entry[2] == os.getpid():
            return os.getpid()
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except FileNotFoundError:
        return None
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        pid = _read_pid(path)
        return int(pid) if pid.isdigit() else -1
    finally:
        os.close(fd)
    return None


def being_written(folder: str | Path) -> str | None:
    """ "being written by another pinchbot process (PID N)" when another process holds ``folder``."""
    pid = holder(folder)
    if pid is None or pid == os.getpid():
        return None
    return f"being written by another pinchbot process (PID {pid if pid > 0 else 'unknown'})"
