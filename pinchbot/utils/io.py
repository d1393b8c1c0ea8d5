"""Atomic writes, safe output replacement, and point-cloud input checks with clear errors.

Nothing already written is lost: every file is written to a temporary sibling and renamed into
place, so a killed process leaves either the old file or the new one, never half of one. Files get
the usual mode (0666 & ~umask, e.g. 0644), not mkstemp's 0600. ``--overwrite`` replaces only what
this package wrote (``prepare_output``), never an input, and only once the new output is complete
(``replace_output``). Clouds coming in are checked for shape, finiteness and units
(``check_cloud_units``: millimetre clouds are refused with a message saying so).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

# The atomic writer itself is on the ground floor (pinchbot.atomic: pinchbot.config writes with it
# too); its names stay importable from here.
from pinchbot.atomic import atomic_write_bytes, atomic_write_text, default_mode
from pinchbot.frames import STAGE_CENTER_XY_M, STAGE_TOP_Z_M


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


# --- Outputs: what --overwrite may replace -------------------------------------------------------
#
# ``--overwrite`` replaces only a file or folder that this package wrote, recognised by a marker:
# a JSON file inside the folder holding given key/values. The markers in use:
#
# * episode store: ``.zattrs`` with ``{"format": "pinchbot-episodes"}`` (pinchbot.data.store);
# * training run folder: ``run.json`` with ``{"format": "pinchbot-run"}`` (pinchbot.policy.run_dir);
# * evaluation folder: ``eval.json`` with ``{"format": "pinchbot-eval"}`` (pinchbot.eval).
#
# A folder holding any other top-level name than the ``allowed`` ones (when given) is not replaced
# either: it holds somebody else's files.


def _marker_problem(path: Path, marker: tuple[str, dict], allowed) -> str | None:
    """Why ``path`` is not a folder this package wrote (None if it is one)."""
    if path.is_symlink():
        return "is a symbolic link"
    if not path.is_dir():
        return "is a file, not a folder PinchBot wrote"
    name, fields = marker
    try:
        content = json.loads((path / name).read_text())
    except (OSError, ValueError):
        return f"has no readable {name} marker, so PinchBot did not write it"
    if not isinstance(content, dict) or any(content.get(k) != v for k, v in fields.items()):
        return f"its {name} does not mark it as written by PinchBot ({fields})"
    if allowed is not None:
        foreign = sorted(p.name for p in path.iterdir() if p.name not in set(allowed))
        if foreign:
            more = " ..." if len(foreign) > 5 else ""
            return f"also holds files PinchBot did not write ({', '.join(foreign[:5])}{more})"
    return None


def check_not_an_input(path: str | Path, inputs=(), what: str = "--out") -> None:
    """Refuse an output equal to, inside, or containing one of the ``inputs`` (paths resolved)."""
    out = Path(path).resolve()
    for src in inputs:
        if src is None:
            continue
        s = Path(src).resolve()
        if out == s or s in out.parents or out in s.parents:
            rel = "is" if out == s else ("is inside" if s in out.parents else "contains")
            raise ValueError(f"{what} {path} {rel} the input {src}; choose another output path")


def prepare_output(
    path: str | Path,
    *,
    overwrite: bool,
    marker: tuple[str, dict],
    inputs=(),
    allowed=None,
    what: str = "--out",
) -> bool:
    """Check that ``path`` may be written; returns True when an existing output will be replaced.

    Raises ValueError when ``path`` is (inside) one of ``inputs`` or exists but was not written by
    this package (see ``marker`` / ``allowed`` above), FileExistsError when it exists and
    ``overwrite`` is False. Nothing is removed here: ``replace_output`` / ``move_aside`` do that.
    """
    path = Path(path)
    check_not_an_input(path, inputs, what)
    if not path.exists() and not path.is_symlink():
        if path.parent.exists() and not path.parent.is_dir():
            raise NotADirectoryError(f"{what} {path}: {path.parent} is a file, not a folder")
        return False
    if not overwrite:
        raise FileExistsError(f"{what} {path}: already exists (pass --overwrite to replace it)")
    problem = _marker_problem(path, marker, allowed)
    if problem:
        raise ValueError(f"{what} {path}: refusing to replace it: it {problem}")
    return True


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path, ignore_errors=True)
    else:
        with contextlib.suppress(FileNotFoundError):
            path.unlink()


def old_path(path: str | Path) -> Path:
    """Where ``move_aside`` keeps the replaced output: the hidden sibling ``.NAME.old``."""
    path = Path(path)
    return path.with_name(f".{path.name}.old")


def move_aside(path: str | Path) -> Path | None:
    """Rename an existing ``path`` to ``.NAME.old`` (replacing an older one); returns it or None."""
    path = Path(path)
    if not path.exists():
        return None
    old = old_path(path)
    _remove(old)
    os.replace(path, old)
    return old


def remove_moved_aside(path: str | Path) -> None:
    """Remove what ``move_aside(path)`` kept, once the new output is complete."""
    _remove(old_path(path))


def make_temp_dir(path: str | Path) -> Path:
    """A new hidden sibling folder ``.NAME.*.tmp`` of ``path`` with the usual folder mode."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp"))
    except OSError as e:  # name the output, not the temporary folder
        raise type(e)(e.errno, f"cannot create {path.name} here ({e.strerror})", str(path.parent)) from None
    os.chmod(tmp, default_mode(is_dir=True))
    return tmp


def install_dir(tmp: str | Path, path: str | Path) -> Path:
    """Rename the finished folder ``tmp`` to ``path``; an existing ``path`` is moved aside first
    and removed only once ``tmp`` is in place (a file or a folder: nothing stray is left)."""
    path = Path(path)
    if path.exists() or path.is_symlink():
        move_aside(path)
        os.replace(tmp, path)
        remove_moved_aside(path)
    else:
        os.replace(tmp, path)
    return path


@contextlib.contextmanager
def replace_output(path: str | Path):
    """Yield a temporary sibling folder that replaces ``path`` only when the block succeeds.

    The old ``path`` stays where it is until the new one is complete, then is moved aside and
    removed; on an error (or a kill) the old one is untouched and the temporary folder is removed
    (a kill leaves a hidden ``.NAME.*.tmp``). Check first with ``prepare_output``.
    """
    tmp = make_temp_dir(path)
    try:
        yield tmp
        install_dir(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


# Training checkpoints use the same mechanism (pinchbot.policy.run_dir.save_checkpoint).
atomic_directory = replace_output


def check_marked_block(path: str | Path, start: str, end: str, what: str) -> str:
    """``path``'s text, or a one-line error when its ``start`` ... ``end`` block (``what``, e.g. "demo-result
    block") cannot be rewritten: file missing, no block, no write permission. Checked before long work."""
    path = Path(path)
    text = path.read_text()
    if text.count(start) != 1 or text.count(end) != 1 or text.index(start) > text.index(end):
        raise ValueError(f"{path}: no {what} ({start} ... {end}) to replace")
    if not os.access(path, os.W_OK) or not os.access(path.parent, os.W_OK):
        raise PermissionError(f"{path}: cannot be rewritten (no write permission)")
    return text


def replace_marked_block(path: str | Path, start: str, end: str, body: str, what: str) -> Path:
    """Replace what lies between the markers ``start`` and ``end`` of ``path`` (a README's generated
    block) by ``body``, atomically; the rest of the file is kept byte for byte. Returns ``path``."""
    path = Path(path)
    head, rest = check_marked_block(path, start, end, what).split(start, 1)
    _, tail = rest.split(end, 1)
    atomic_write_text(path, f"{head}{start}\n{body}{end}{tail}")
    return path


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


# A clay cloud in metres spans a few centimetres to a few decimetres; the robot-frame workspace
# around the stage (pinchbot.frames) is CLOUD_WORKSPACE_M. A cloud larger than MAX_CLOUD_EXTENT_M is
# in other units: an extent 1000x a bowl's is millimetres, 100x is centimetres.
MAX_CLOUD_EXTENT_M = 1.0
_BOWL_EXTENT_M = (0.02, 0.5)
CLOUD_WORKSPACE_M = (
    (STAGE_CENTER_XY_M[0] - 0.4, STAGE_CENTER_XY_M[0] + 0.4),
    (STAGE_CENTER_XY_M[1] - 0.4, STAGE_CENTER_XY_M[1] + 0.4),
    (STAGE_TOP_Z_M - 0.15, STAGE_TOP_Z_M + 0.5),
)


def _units_hint(extent: float) -> str:
    lo, hi = _BOWL_EXTENT_M
    if lo <= extent / 1000.0 <= hi:
        return "; it looks like millimetres (divide by 1000)"
    if lo <= extent / 100.0 <= hi:
        return "; it looks like centimetres (divide by 100)"
    return ""


def check_cloud_units(points, name: str = "cloud", in_workspace: bool = False) -> np.ndarray:
    """``validate_cloud`` plus plausibility in metres: returns float64 (N, 3) or raises ValueError.

    The cloud must span at most ``MAX_CLOUD_EXTENT_M`` (the message names millimetres or
    centimetres when the extent says so); with ``in_workspace`` every point must also lie in
    ``CLOUD_WORKSPACE_M`` (robot base frame, m), for clouds that are executed against or stored.
    """
    arr = validate_cloud(points, name)
    lo, hi = arr.min(axis=0), arr.max(axis=0)
    extent = float((hi - lo).max())
    if extent > MAX_CLOUD_EXTENT_M:
        raise ValueError(
            f"{name}: the cloud spans {extent:.4g} units, but clouds are in metres and a clay "
            f"cloud spans < {MAX_CLOUD_EXTENT_M} m{_units_hint(extent)}"
        )
    if in_workspace:
        for axis, (a, b), l, h in zip("xyz", CLOUD_WORKSPACE_M, lo, hi):
            if l < a or h > b:
                scale = float(np.abs(arr).max())
                hint = " (it looks like millimetres)" if scale > 100 * b else ""
                raise ValueError(
                    f"{name}: {axis} spans {l:.4g}..{h:.4g}, outside the workspace {a:.3f}..{b:.3f} m "
                    f"of the robot base frame{hint}; clouds are in metres in the robot base frame"
                )
    return arr


_PLY_MAGIC = b"ply"
_NPY_MAGIC = b"\x93NUMPY"


def load_cloud(path: str | Path) -> np.ndarray:
    """Read a cloud from ``.npy`` (N, 3) or ``.ply`` (points or mesh vertices) -> float64 (N, 3)."""
    path = Path(path)
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such file")
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a folder, expected a .npy or .ply file")
    suffix = path.suffix.lower()
    with open(path, "rb") as f:
        head = f.read(8)
    if suffix == ".npy":
        if not head.startswith(_NPY_MAGIC[:6]):
            raise ValueError(f"{path}: not a numpy array file (.npy files start with \\x93NUMPY)")
        try:
            arr = np.load(path, allow_pickle=False)
        except ValueError as e:
            raise ValueError(f"{path}: not a plain .npy array ({e})") from e
    elif suffix == ".ply":
        if not head.startswith(_PLY_MAGIC) or head[3:4] not in (b"\n", b"\r"):
            raise ValueError(f"{path}: not a valid PLY file (it does not start with a 'ply' header)")
        import open3d as o3d

        # Open3D prints its warnings on stdout (breaking JSON output): errors only.
        o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
        arr = np.asarray(o3d.io.read_point_cloud(str(path)).points)
        if arr.size == 0:
            raise ValueError(f"{path}: the PLY file holds no points (or could not be parsed)")
    else:
        raise ValueError(f"{path}: unsupported cloud format {suffix!r} (use .npy or .ply)")
    return check_cloud_units(arr, name=str(path))
