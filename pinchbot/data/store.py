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

Root attributes: ``format``, ``version``, ``frames`` / ``units`` (text), ``n_points``,
``episode_info`` (each episode's ``info`` dict, JSON), ``observation`` (how the clouds were
observed: "oracle" samples of the true surface or the "cameras" pipeline; absent = "oracle") and
``complete``. Keeping one row per state
keeps a single ``episode_ends`` meaningful for clouds and actions alike; DP-style loaders that ignore
``action_valid`` see the final state paired with a repeat of the last action (their own padding rule).

Writes are atomic: everything goes into a hidden temporary sibling (``.NAME.*.tmp``) whose root
attribute ``complete`` is set last, and only then is it renamed to ``path``. A killed writer leaves
no ``path`` at all, and the temporary folder is refused by the reader as incomplete.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from pinchbot.data.episode import Episode
from pinchbot.frames import HOME_ACTION, PHYSICAL_ACTION_DIM

STORE_FORMAT = "pinchbot-episodes"
STORE_VERSION = 1
SOURCE_CODES = ("sim", "real")
_CHUNK_ROWS = 64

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


class EpisodeStoreWriter:
    """Stream episodes into a new store; nothing appears at ``path`` until ``finish()``.

    ``EpisodeStoreWriter(path, attrs=None, overwrite=False)``; ``.add(episode)`` appends one episode;
    ``.finish() -> Path`` marks the store complete and renames it into place; ``.abort()`` removes the
    temporary folder. Usable as a context manager (finishes on success, aborts on error).
    """

    def __init__(self, path: str | Path, attrs: dict | None = None, overwrite: bool = False):
        import zarr

        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(
                f"{self.path}: already exists (pass overwrite=True / --overwrite to replace it)"
            )
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._tmp = Path(tempfile.mkdtemp(dir=self.path.parent, prefix=f".{self.path.name}.", suffix=".tmp"))
        self._root = zarr.open_group(str(self._tmp), mode="w", zarr_format=2)
        attrs_all = {**DEFAULT_ATTRS, **(attrs or {})}
        self._root.attrs.update(
            {
                **attrs_all,
                "format": STORE_FORMAT,
                "version": STORE_VERSION,
                "complete": False,
                "source_codes": list(SOURCE_CODES),
            }
        )
        self._data = self._root.require_group("data")
        self._meta = self._root.require_group("meta")
        self._n_points: int | None = None
        self._rows = 0
        self._ends: list[int] = []
        self._heights: list[float] = []
        self._diameters: list[float] = []
        self._seeds: list[int] = []
        self._sources: list[int] = []
        self._infos: list[dict] = []
        self._done = False

    def _create_arrays(self, n_points: int) -> None:
        self._data.create_array(
            "point_cloud", shape=(0, n_points, 3), chunks=(_CHUNK_ROWS, n_points, 3), dtype="float32"
        )
        self._data.create_array(
            "action", shape=(0, PHYSICAL_ACTION_DIM), chunks=(1024, PHYSICAL_ACTION_DIM), dtype="float32"
        )
        self._data.create_array("action_valid", shape=(0,), chunks=(4096,), dtype="bool")
        self._data.create_array("state", shape=(0, 8), chunks=(1024, 8), dtype="float32")

    def add(self, ep: Episode) -> None:
        """Append one episode (its T+1 clouds, T actions and meta)."""
        if self._done:
            raise RuntimeError(f"{self.path}: writer already finished or aborted")
        if not isinstance(ep, Episode):
            raise TypeError(f"EpisodeStoreWriter.add expects an Episode, got {type(ep).__name__}")
        n = ep.clouds.shape[1]
        if self._n_points is None:
            self._n_points = n
            self._create_arrays(n)
        elif n != self._n_points:
            raise ValueError(
                f"episode {len(self._ends)}: clouds have {n} points, the store holds {self._n_points}"
            )
        t = ep.length
        if t < 1:
            raise ValueError(f"episode {len(self._ends)}: needs at least one action")
        actions = np.concatenate([ep.actions, ep.actions[-1:]], axis=0)
        valid = np.ones(t + 1, dtype=bool)
        valid[-1] = False
        state = np.empty((t + 1, 8), dtype=np.float32)
        state[0] = HOME_ACTION
        state[1:, :7] = ep.actions
        state[1:, 7] = -1.0
        r0, r1 = self._rows, self._rows + t + 1
        for name, values in (
            ("point_cloud", ep.clouds),
            ("action", actions),
            ("action_valid", valid),
            ("state", state),
        ):
            arr = self._data[name]
            arr.resize((r1, *arr.shape[1:]))
            arr[r0:r1] = values
        self._rows = r1
        self._ends.append(r1)
        self._heights.append(float(ep.initial_height_m))
        self._diameters.append(float(ep.goal_diameter_m))
        self._seeds.append(int(ep.seed))
        self._sources.append(SOURCE_CODES.index(ep.source))
        self._infos.append(json.loads(json.dumps(ep.info, default=_json_default)))

    def finish(self) -> Path:
        """Write meta, mark complete, rename into place (replacing an old store only now)."""
        if self._done:
            raise RuntimeError(f"{self.path}: writer already finished or aborted")
        if not self._ends:
            self.abort()
            raise ValueError(f"{self.path}: no episodes were added; refusing to write an empty store")
        for name, values, dtype in (
            ("episode_ends", self._ends, "int64"),
            ("initial_height_m", self._heights, "float64"),
            ("goal_diameter_m", self._diameters, "float64"),
            ("seed", self._seeds, "int64"),
            ("source_code", self._sources, "uint8"),
        ):
            arr = np.asarray(values, dtype=dtype)
            self._meta.create_array(name, shape=arr.shape, chunks=(max(len(arr), 1),), dtype=dtype)[:] = arr
        self._root.attrs.update(
            {
                "n_points": int(self._n_points),
                "episode_info": self._infos,
                "n_episodes": len(self._ends),
                "complete": True,
            }
        )
        if self.path.exists():
            old = self.path.with_name(f".{self.path.name}.old")
            shutil.rmtree(old, ignore_errors=True)
            os.replace(self.path, old)
            os.replace(self._tmp, self.path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(self._tmp, self.path)
        self._done = True
        return self.path

    def abort(self) -> None:
        self._done = True
        shutil.rmtree(self._tmp, ignore_errors=True)

    def __len__(self) -> int:
        return len(self._ends)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None and not self._done:
            self.finish()
        elif not self._done:
            self.abort()
        return False


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def write_episodes(
    path: str | Path,
    episodes: Iterable[Episode],
    attrs: dict | None = None,
    progress: bool = False,
    overwrite: bool = True,
) -> Path:
    """Write ``episodes`` to a new store at ``path`` atomically; returns ``path``."""
    items = episodes
    if progress:
        from tqdm import tqdm

        items = tqdm(episodes, desc=f"writing {Path(path).name}", unit="episode")
    writer = EpisodeStoreWriter(path, attrs=attrs, overwrite=overwrite)
    try:
        for ep in items:
            writer.add(ep)
    except BaseException:
        writer.abort()
        raise
    return writer.finish()


class EpisodeStore:
    """Read access to a complete store: ``len(store)``, ``store.episode(k)``, ``store.summary()``."""

    def __init__(self, path: str | Path):
        import zarr

        self.path = Path(path)
        if not self.path.exists():
            raise FileNotFoundError(f"{self.path}: no such episode store")
        try:
            root = zarr.open_group(str(self.path), mode="r")
        except Exception as e:  # zarr raises several types for non-stores
            raise IncompleteStoreError(f"{self.path}: not a zarr store ({e})") from e
        attrs = dict(root.attrs)
        if attrs.get("format") != STORE_FORMAT:
            raise IncompleteStoreError(
                f"{self.path}: not a PinchBot episode store (format={attrs.get('format')!r})"
            )
        if attrs.get("complete") is not True:
            raise IncompleteStoreError(
                f"{self.path}: the store is incomplete (its write was interrupted); write it again"
            )
        try:
            self._ends = np.asarray(root["meta/episode_ends"][:], dtype=np.int64)
            self._meta = {
                k: np.asarray(root[f"meta/{k}"][:])
                for k in ("initial_height_m", "goal_diameter_m", "seed", "source_code")
            }
            self._arrays = {k: root[f"data/{k}"] for k in ("point_cloud", "action", "action_valid", "state")}
        except KeyError as e:
            raise IncompleteStoreError(f"{self.path}: missing array {e}") from e
        rows = int(self._ends[-1]) if len(self._ends) else 0
        for k, arr in self._arrays.items():
            if arr.shape[0] != rows:
                raise IncompleteStoreError(
                    f"{self.path}: data/{k} has {arr.shape[0]} rows, episode_ends says {rows}"
                )
        if np.any(np.diff(np.concatenate([[0], self._ends])) < 2):
            raise IncompleteStoreError(
                f"{self.path}: meta/episode_ends is not increasing by >= 2 rows per episode"
            )
        self.attrs = attrs
        self.observation = str(attrs.get("observation", "oracle"))
        self._source_codes = tuple(attrs.get("source_codes", SOURCE_CODES))
        self._cache: dict[str, np.ndarray] = {}

    def __len__(self) -> int:
        return len(self._ends)

    def _array(self, name: str) -> np.ndarray:
        if name not in self._cache:
            self._cache[name] = np.asarray(self._arrays[name][:])
        return self._cache[name]

    def _rows_of(self, name: str, sl: slice) -> np.ndarray:
        """Rows of one array: from memory once everything was read, else only the chunks needed."""
        if name in self._cache:
            return self._cache[name][sl]
        return np.asarray(self._arrays[name][sl])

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
        self._array("point_cloud"), self._array("action")  # one sequential read of everything
        return [self.episode(k) for k in range(len(self))]

    def summary(self) -> dict:
        """Counts, lengths, diameters and action ranges, for ``pinchbot dataset info``."""
        lengths = np.diff(np.concatenate([[0], self._ends])) - 1
        actions = self._array("action")[self._array("action_valid")]
        sources = [self._source_codes[int(c)] for c in self._meta["source_code"]]
        return {
            "path": str(self.path),
            "episodes": len(self),
            "actions": int(lengths.sum()),
            "n_points": int(self.attrs.get("n_points", self._arrays["point_cloud"].shape[1])),
            "observation": self.observation,
            "length_min": int(lengths.min()),
            "length_mean": float(lengths.mean()),
            "length_max": int(lengths.max()),
            "lengths": lengths.tolist(),
            "goal_diameter_m": self._meta["goal_diameter_m"].tolist(),
            "initial_height_m": self._meta["initial_height_m"].tolist(),
            "sources": {s: sources.count(s) for s in sorted(set(sources))},
            "action_min": actions.min(axis=0).tolist(),
            "action_max": actions.max(axis=0).tolist(),
            "action_names": list(DEFAULT_ATTRS["action_names"]),
        }


def read_episodes(path: str | Path) -> list[Episode]:
    """All episodes of a complete store (raises ``IncompleteStoreError`` for an interrupted write)."""
    return EpisodeStore(path).episodes()
