"""Episode store: zarr in the Diffusion Policy / DP3 replay-buffer layout, written atomically.

Layout (zarr format 2, so DP / DP3 readers open it; R = sum over episodes of T_k + 1 rows)::

    data/point_cloud   (R, N, 3) float32  [m], robot base frame; row r is one observed state
    data/action        (R, 7)    float32  [x, y, z, Rx, Ry, Rz, d] (m, deg): the action taken FROM
                                          that state; the final state of each episode has no action,
                                          so its row repeats the episode's last action ...
    data/action_valid  (R,)      bool     ... and is flagged False here
    data/state         (R, 8)    float32  the previous action (DP3 "agent_pos"): HOME_ACTION in the
                                          first row of an episode, gamma -1 everywhere
    meta/episode_ends  (E,)      int64    cumulative row counts (DP convention); episode k has
                                          T_k + 1 rows, so T_k = rows - 1 actions
    meta/initial_height_m, meta/goal_diameter_m (E,) float64; meta/seed (E,) int64;
    meta/source_code   (E,)      uint8    index into attrs["source_codes"] ("sim", "real")

Root attributes (``.zattrs``, the store's commit record): ``format`` ("pinchbot-episodes", also the
marker that lets ``--overwrite`` replace it), ``version`` (2), ``frames`` / ``units`` (text),
``n_points``, ``rows``, ``n_episodes``, ``episodes`` (the meta columns as lists), ``episode_info``
(each episode's ``info`` dict), ``observation`` (how the clouds were observed: "oracle" samples of
the true surface or the "cameras" pipeline; absent = "oracle"), ``chunks`` (the manifest:
``[nbytes, crc32]`` of every chunk file of every array, by array name), ``complete``, and for a
durable collection its ``plan``.

Keeping one row per state keeps a single ``episode_ends`` meaningful for clouds and actions alike;
DP-style loaders that ignore ``action_valid`` see the final state paired with a repeat of the last
action (their own padding rule).

Writing (``pinchbot.data.store_writer``) is atomic (a hidden ``.NAME.*.tmp`` renamed into place at
the end) or durable (``pinchbot collect``: every finished episode committed, resumable).

Stores verify themselves: opening checks that every chunk file of every array exists with the size
in the manifest (cheap: one ``stat`` per chunk); reading checks each chunk's CRC-32 before
decompressing it; ``verify_store`` / ``pinchbot dataset verify`` reads everything. A damaged store
is a ``DamagedStoreError`` naming the array and the chunk, never zeros and never a crash. Version-1
stores (no manifest) are checked for missing chunks only.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from pinchbot.data.chunks import ChunkedArray, DamagedStoreError
from pinchbot.data.episode import Episode
from pinchbot.utils.io import prepare_output
from pinchbot.utils.lock import being_written, is_lock_file

STORE_FORMAT = "pinchbot-episodes"
STORE_VERSION = 2
SOURCE_CODES = ("sim", "real")
# name -> (row shape ("N" = points per cloud), chunk rows, dtype)
DATA_ARRAYS = {
    "data/point_cloud": (("N", 3), 64, "float32"),
    "data/action": ((7,), 1024, "float32"),
    "data/action_valid": ((), 4096, "bool"),
    "data/state": ((8,), 1024, "float32"),
}
META_ARRAYS = {
    "episode_ends": "int64",
    "initial_height_m": "float64",
    "goal_diameter_m": "float64",
    "seed": "int64",
    "source_code": "uint8",
}
STORE_MARKER = (".zattrs", {"format": STORE_FORMAT})
STORE_NAMES = (".zgroup", ".zattrs", "data", "meta")

DEFAULT_ATTRS = {
    "frames": "robot base frame, z up; clay stage centre (0.630, -0.0054) m; Euler 'xyz' relative to "
    "the gripper pointing straight down (see pinchbot.frames)",
    "units": {
        "point_cloud": "m",
        "action": ["m", "m", "m", "deg", "deg", "deg", "m"],
        "state": ["m", "m", "m", "deg", "deg", "deg", "m", "gamma"],
        "initial_height_m": "m",
        "goal_diameter_m": "m",
    },
    "action_names": ["x_m", "y_m", "z_m", "rx_deg", "ry_deg", "rz_deg", "d_m"],
}


class IncompleteStoreError(ValueError):
    """The store was not finished (interrupted write) or is not a PinchBot episode store."""


def read_record(path: str | Path) -> dict | None:
    """The root ``.zattrs`` of a store folder (None if there is none or it is not JSON)."""
    try:
        rec = json.loads((Path(path) / ".zattrs").read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) else None


def prepare_store_output(path: str | Path, overwrite: bool, inputs=()) -> bool:
    """``utils.io.prepare_output`` for an episode store: only a PinchBot store is replaced, and only when
    every file in it, at every depth, is one PinchBot writes (:func:`foreign_files`)."""
    replacing = prepare_output(
        path, overwrite=overwrite, marker=STORE_MARKER, inputs=inputs, allowed=STORE_NAMES
    )
    if replacing:
        foreign = foreign_files(path)
        if foreign:
            more = f" and {len(foreign) - 5} more" if len(foreign) > 5 else ""
            raise ValueError(
                f"--out {path}: refusing to replace it: it also holds files PinchBot did not write "
                f"({', '.join(foreign[:5])}{more}); move them out first"
            )
    return replacing


_CHUNK_NAME = re.compile(r"^\d+(\.\d+)*$")
_GROUP_FILES = {".zgroup", ".zattrs"}


def _is_temporary(name: str) -> bool:
    """A temporary file of an atomic write (``.NAME.*.tmp``) that a killed writer left."""
    return name.startswith(".") and name.endswith(".tmp")


def foreign_files(path: str | Path) -> list[str]:
    """Files and folders inside the store ``path`` that PinchBot does not write (paths relative to it):
    anything but the groups' ``.zgroup`` / ``.zattrs``, the arrays of ``DATA_ARRAYS`` / ``META_ARRAYS``
    with their ``.zarray`` and chunk files (``0.0.0`` ...), and temporaries of atomic writes."""
    root = Path(path)
    arrays = {"data": {k.split("/")[1] for k in DATA_ARRAYS}, "meta": set(META_ARRAYS)}
    foreign = [p.name for p in root.iterdir() if p.name not in STORE_NAMES and not is_lock_file(p.name)]
    for group, names in arrays.items():
        folder = root / group
        if not folder.is_dir() or folder.is_symlink():
            continue
        for p in sorted(folder.iterdir()):
            rel = f"{group}/{p.name}"
            if p.name in _GROUP_FILES or _is_temporary(p.name):
                continue
            if p.name not in names or not p.is_dir() or p.is_symlink():
                foreign.append(rel)
                continue
            for q in sorted(p.iterdir()):
                ok = q.name in (".zarray", ".zattrs") or _CHUNK_NAME.match(q.name) or _is_temporary(q.name)
                if not ok or not q.is_file() or q.is_symlink():
                    foreign.append(f"{rel}/{q.name}")
    return sorted(foreign)


class EpisodeStore:
    """Read access to a store: ``len(store)``, ``store.episode(k)``, ``store.summary()``.

    ``EpisodeStore(path, partial=False)``: an incomplete store (an interrupted write) is refused
    unless ``partial``, which reads the episodes committed so far (durable collections). Opening
    checks every chunk's presence and size; reading checks its CRC-32 (module docstring).
    """

    def __init__(self, path: str | Path, partial: bool = False):
        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such episode store")
        if not self.path.is_dir():
            raise IncompleteStoreError(f"{self.path}: not an episode store (a file, not a zarr folder)")
        attrs = read_record(self.path)
        if attrs is None:
            raise IncompleteStoreError(f"{self.path}: not a zarr store (no readable .zattrs)")
        if attrs.get("format") != STORE_FORMAT:
            raise IncompleteStoreError(
                f"{self.path}: not a PinchBot episode store (format={attrs.get('format')!r})"
            )
        self.complete = attrs.get("complete") is True
        # Another process writing the store now (None: nobody, or it was interrupted).
        self.being_written = None if self.complete else being_written(self.path)
        plan = attrs.get("plan")
        if not self.complete and not (partial and plan is not None):
            if plan is not None:
                done, total = attrs.get("n_episodes", 0), plan.get("episodes", "?")
                why = (
                    f"it is {self.being_written}; wait for it to finish"
                    if self.being_written
                    else "an interrupted `pinchbot collect`; run the same command again to resume it"
                )
                raise IncompleteStoreError(
                    f"{self.path}: the store is incomplete: {done} of {total} episodes ({why})"
                )
            if self.being_written:
                raise IncompleteStoreError(
                    f"{self.path}: the store is {self.being_written}; wait for it to finish"
                )
            raise IncompleteStoreError(
                f"{self.path}: the store is incomplete (its write was interrupted); write it again"
            )
        if not self.complete and attrs.get("n_points") is None:  # no episode committed yet: no arrays
            why = self.being_written or "interrupted before its first episode"
            raise IncompleteStoreError(
                f"{self.path}: no finished episode yet: 0 of {plan.get('episodes', '?')} episodes ({why})"
            )
        self.attrs = attrs
        self.version = int(attrs.get("version", 1))
        self._manifest = attrs.get("chunks") if self.version >= 2 else None
        self._pending = attrs.get("pending") or {}
        try:
            self._arrays = {k.split("/")[1]: ChunkedArray(self.path, k) for k in DATA_ARRAYS}
        except KeyError as e:
            raise DamagedStoreError(f"{self.path}: .zarray of {e} is malformed") from e
        if self._manifest is None:  # version 1: zarr skipped all-fill chunks where that can happen
            self._arrays["action_valid"].missing_is_fill = True
        self.check_chunks(self._arrays.values(), self._rows_from_record())
        meta_arrays = []
        if self.complete:
            meta_arrays = [ChunkedArray(self.path, f"meta/{k}") for k in META_ARRAYS]
            for a in meta_arrays:
                a.missing_is_fill = self._manifest is None
            self.check_chunks(meta_arrays, None)
            self._meta = {a.name.split("/")[1]: self._read(a, 0, a.rows) for a in meta_arrays}
        else:
            self._meta = {k: np.asarray(attrs["episodes"][k], dtype=dt) for k, dt in META_ARRAYS.items()}
        self._meta_arrays = meta_arrays
        self._ends = np.asarray(self._meta.pop("episode_ends"), dtype=np.int64)
        if not self.complete and attrs.get("n_episodes") is not None:
            self._ends = self._ends[: int(attrs["n_episodes"])]
        rows = int(self._ends[-1]) if len(self._ends) else 0
        for k, arr in self._arrays.items():
            if self.complete and arr.rows != rows:
                raise DamagedStoreError(
                    f"{self.path}: data/{k} has {arr.rows} rows, episode_ends says {rows}"
                )
        self._rows = rows
        if np.any(np.diff(np.concatenate([[0], self._ends])) < 2):
            raise DamagedStoreError(
                f"{self.path}: meta/episode_ends is not increasing by >= 2 rows per episode"
            )
        self.observation = str(attrs.get("observation", "oracle"))
        self._source_codes = tuple(attrs.get("source_codes", SOURCE_CODES))
        self._cache: dict[str, np.ndarray] = {}

    def _rows_from_record(self) -> int | None:
        return int(self.attrs["rows"]) if self.version >= 2 and not self.complete else None

    def check_chunks(self, arrays, rows: int | None) -> None:
        """Every chunk of ``arrays`` (up to ``rows`` rows, default their shape) present, of the right size."""
        for arr in arrays:
            n = arr.n_chunks(arr.rows if rows is None else rows)
            man = None if self._manifest is None else self._manifest.get(arr.name)
            if self._manifest is not None and (man is None or len(man) < n):
                raise DamagedStoreError(
                    f"{self.path}: the manifest lists no checksums for all chunks of {arr.name}"
                )
            pend = self._pending.get(arr.name, {})
            for i in range(n):
                alt = [pend[str(i)]] if str(i) in pend else ()
                arr.check_present(i, None if man is None else man[i], alt)

    def _read(self, arr: ChunkedArray, start: int, stop: int) -> np.ndarray:
        man = None if self._manifest is None else self._manifest.get(arr.name)
        return arr.read_rows(start, stop, man, self._pending.get(arr.name))

    def __len__(self) -> int:
        return len(self._ends)

    def _array(self, name: str) -> np.ndarray:
        if name not in self._cache:
            self._cache[name] = self._read(self._arrays[name], 0, self._rows)
        return self._cache[name]

    def _rows_of(self, name: str, sl: slice) -> np.ndarray:
        """Rows of one array: from memory once everything was read, else only the chunks needed."""
        if name in self._cache:
            return self._cache[name][sl]
        return self._read(self._arrays[name], sl.start, sl.stop)

    def rows(self, k: int) -> slice:
        if not -len(self) <= k < len(self):
            raise IndexError(f"{self.path}: episode {k} out of range (store holds {len(self)})")
        k = k % len(self)
        start = 0 if k == 0 else int(self._ends[k - 1])
        return slice(start, int(self._ends[k]))

    def episode(self, k: int) -> Episode:
        """Episode ``k`` as an in-memory ``Episode`` (clouds (T+1, N, 3), actions (T, 7))."""
        sl = self.rows(k)
        k = k % len(self)
        infos = self.attrs.get("episode_info") or [{}] * len(self)
        return Episode(
            clouds=self._rows_of("point_cloud", sl),
            actions=self._rows_of("action", sl)[:-1],
            initial_height_m=float(self._meta["initial_height_m"][k]),
            goal_diameter_m=float(self._meta["goal_diameter_m"][k]),
            seed=int(self._meta["seed"][k]),
            source=self._source_codes[int(self._meta["source_code"][k])],
            info=dict(infos[k]),
        )

    def episodes(self) -> list[Episode]:
        for name in self._arrays:  # one sequential read of everything, every chunk checked
            self._array(name)
        return [self.episode(k) for k in range(len(self))]

    def summary(self) -> dict:
        """Counts, lengths, diameters and action ranges, for ``pinchbot dataset info``."""
        if not len(self):
            raise IncompleteStoreError(f"{self.path}: no finished episode yet")
        lengths = np.diff(np.concatenate([[0], self._ends])) - 1
        actions = self._array("action")[self._array("action_valid")]
        sources = [self._source_codes[int(c)] for c in self._meta["source_code"][: len(self)]]
        plan = self.attrs.get("plan") or {}
        return {
            "path": str(self.path),
            "complete": self.complete,
            "being_written": self.being_written,
            "planned_episodes": plan.get("episodes", len(self)),
            "episodes": len(self),
            "actions": int(lengths.sum()),
            "n_points": int(self.attrs.get("n_points", self._arrays["point_cloud"].row_shape[0])),
            "observation": self.observation,
            "length_min": int(lengths.min()),
            "length_mean": float(lengths.mean()),
            "length_max": int(lengths.max()),
            "lengths": lengths.tolist(),
            "goal_diameter_m": self._meta["goal_diameter_m"][: len(self)].tolist(),
            "initial_height_m": self._meta["initial_height_m"][: len(self)].tolist(),
            "sources": {s: sources.count(s) for s in sorted(set(sources))},
            "action_min": actions.min(axis=0).tolist(),
            "action_max": actions.max(axis=0).tolist(),
            "action_names": list(DEFAULT_ATTRS["action_names"]),
        }

    def verify(self) -> dict:
        """Read and check every chunk of every array (CRC-32, decompression, finite values)."""
        arrays = list(self._arrays.values()) + self._meta_arrays
        checked = 0
        for arr in arrays:
            rows = arr.rows if arr.name.startswith("meta/") else self._rows
            values = self._read(arr, 0, rows)
            checked += arr.n_chunks(rows)
            if values.dtype.kind == "f" and not np.all(np.isfinite(values)):
                raise DamagedStoreError(f"{self.path}: {arr.name} holds NaN/inf values")
        return {
            "path": str(self.path),
            "complete": self.complete,
            "being_written": self.being_written,
            "episodes": len(self),
            "chunks_checked": checked,
            "checksums": self._manifest is not None,
        }


def read_episodes(path: str | Path) -> list[Episode]:
    """All episodes of a complete store (raises ``IncompleteStoreError`` for an interrupted write)."""
    return EpisodeStore(path).episodes()


def verify_store(path: str | Path, partial: bool = True) -> dict:
    """Full check of a store; raises ``DamagedStoreError`` naming the first damaged array and chunk."""
    return EpisodeStore(path, partial=partial).verify()
