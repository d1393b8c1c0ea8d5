"""Atomic writes and point-cloud file I/O with clear errors.

Nothing already written is lost: every file is written to a temporary sibling and renamed into
place, so a killed process leaves either the old file or the new one, never half of one.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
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


def atomic_write_json(path: str | Path, obj) -> None:
    atomic_write_text(path, json.dumps(obj, indent=2, default=_json_default) + "\n")


def read_json(path: str | Path):
    """Parse a JSON file; a malformed one is a ValueError naming the file."""
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from e


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


def atomic_save_figure(fig, path: str | Path, **savefig_kwargs) -> Path:
    """Write a matplotlib figure as PNG (110 dpi) atomically and close it."""
    import io

    import matplotlib.pyplot as plt

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, **savefig_kwargs)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())
    return Path(path)


@contextlib.contextmanager
def atomic_directory(path: str | Path):
    """Yield a temporary directory that replaces ``path`` only when the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def validate_cloud(points, name: str = "cloud", n_points: int | None = None) -> np.ndarray:
    """Return ``points`` as float64 (N, 3), or raise ValueError naming what is wrong."""
    arr = np.asarray(points)
    if arr.ndim != 2 or arr.shape[-1] != 3:
        raise ValueError(f"{name}: expected a point cloud of shape (N, 3), got shape {arr.shape}")
    if arr.shape[0] == 0:
        raise ValueError(f"{name}: the point cloud is empty")
    if not np.issubdtype(arr.dtype, np.number):
        raise ValueError(f"{name}: expected numbers, got dtype {arr.dtype}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: the point cloud holds {int((~np.isfinite(arr)).sum())} NaN/inf values")
    if n_points is not None and arr.shape[0] != n_points:
        raise ValueError(f"{name}: expected {n_points} points, got {arr.shape[0]}")
    return arr.astype(np.float64)


def load_cloud(path: str | Path) -> np.ndarray:
    """Read a cloud from ``.npy`` (N, 3) or ``.ply`` (points or mesh vertices) -> float64 (N, 3)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    suffix = path.suffix.lower()
    if suffix == ".npy":
        try:
            arr = np.load(path, allow_pickle=False)
        except ValueError as e:
            raise ValueError(f"{path}: not a plain .npy array ({e})") from e
    elif suffix == ".ply":
        import open3d as o3d

        arr = np.asarray(o3d.io.read_point_cloud(str(path)).points)
    else:
        raise ValueError(f"{path}: unsupported cloud format {suffix!r} (use .npy or .ply)")
    return validate_cloud(arr, name=str(path))
