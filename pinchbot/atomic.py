"""Atomic file writes: a killed process leaves the old file or the new one, never half of one.

The ground floor's one writer: a file is written to a temporary sibling, flushed to disk and renamed
into place, with the usual mode (0666 & ~umask, e.g. 0644), not mkstemp's 0600. ``pinchbot.config``
writes configs with it and ``pinchbot.utils.io`` builds the rest of the package's output handling on
it (JSON, figures, folders replaced only once complete), re-exporting these names.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path


def _umask() -> int:
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def default_mode(is_dir: bool) -> int:
    """What ``open``/``mkdir`` would give (0644 / 0755 with the usual umask); mkstemp gives 0600."""
    return (0o777 if is_dir else 0o666) & ~_umask()


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary sibling, fsync and rename; mode 0666 & ~umask."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    except OSError as e:  # name the file, not the temporary one
        raise type(e)(e.errno, f"cannot write {path.name} here ({e.strerror})", str(path.parent)) from None
    try:
        os.fchmod(fd, default_mode(is_dir=False))
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def atomic_write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())
