"""Writing episode stores (layout in ``pinchbot.data.store``): atomic, or durable and resumable.

* ``EpisodeStoreWriter(path)`` (atomic, the default) writes into a hidden sibling ``.NAME.*.tmp``
  and renames it into place at ``finish()``: nothing appears at ``path`` before, and an existing
  store is replaced only then.
* ``EpisodeStoreWriter(path, plan={...})`` (durable, used by ``pinchbot collect``) writes at
  ``path`` itself and commits every episode: after ``add`` returns, a SIGKILL leaves a store that
  ``EpisodeStore(path, partial=True)`` reads up to that episode. A later writer with the same
  ``plan`` resumes it (``writer.resumed`` episodes are already there; all of them when it had
  finished, and then ``finish()`` just returns) and ends with the same arrays as an uninterrupted
  run. A store it replaces (``overwrite``) is moved aside to ``.NAME.old``
  until the new one is complete.

A commit is the root ``.zattrs`` written atomically (temporary file + fsync + rename) after the
episode's chunk files: before overwriting chunks that already hold committed rows, the writer
commits their new checksums as ``pending``, so a reader accepts either version of such a chunk (both
hold the committed rows unchanged) and nothing committed is ever unverifiable.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from pinchbot.data.chunks import ChunkedArray, DamagedStoreError, checksum, create_array, write_group
from pinchbot.data.episode import Episode
from pinchbot.data.store import (
    DATA_ARRAYS,
    DEFAULT_ATTRS,
    META_ARRAYS,
    SOURCE_CODES,
    STORE_FORMAT,
    STORE_VERSION,
    EpisodeStore,
    IncompleteStoreError,
    prepare_store_output,
    read_record,
)
from pinchbot.frames import HOME_ACTION
from pinchbot.utils.io import (
    atomic_write_json,
    install_dir,
    make_temp_dir,
    move_aside,
    remove_moved_aside,
)
from pinchbot.utils.lock import FolderLock


def _json_default(o):
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer, np.bool_)):
        return o.item()
    return str(o)


def _damage(path: Path) -> str | None:
    """Why the complete store at ``path`` fails a full check (every chunk's CRC-32), or None."""
    try:
        EpisodeStore(path).verify()
    except (DamagedStoreError, IncompleteStoreError) as e:
        return str(e)
    return None


def _normalised(obj):
    return json.loads(json.dumps(obj, default=_json_default))


class EpisodeStoreWriter:
    """Stream episodes into a store: ``.add(episode)``, ``.finish() -> Path``, ``.abort()``.

    ``EpisodeStoreWriter(path, attrs=None, overwrite=False, plan=None, inputs=())``: ``plan`` (a
    JSON-able dict saying what will be written, e.g. the collect arguments) makes it durable and
    resumable (module docstring); ``inputs`` are paths the store must not replace or lie in.
    Usable as a context manager (finishes on success, aborts on error).
    """

    def __init__(self, path, attrs: dict | None = None, overwrite: bool = False, plan=None, inputs=()):
        self.path = Path(path)
        self.durable = plan is not None
        self.plan = _normalised(plan) if self.durable else None
        self.resumed = 0
        self._done = False
        self._pending: dict = {}
        self._finished_before = False
        # One writer at a time (another one's --overwrite included): held until finish() or abort().
        self._lock = FolderLock(self.path, "the store").acquire()
        try:
            self._open(attrs, overwrite, inputs)
        except BaseException:
            self._lock.release()
            raise

    def _open(self, attrs, overwrite: bool, inputs) -> None:
        old = read_record(self.path) if self.durable and self.path.is_dir() else None
        if old is not None and old.get("format") == STORE_FORMAT and old.get("plan") == self.plan:
            if old.get("complete") is True:  # the same durable write finished before: nothing to do ...
                damage = _damage(self.path)
                if damage is None:
                    self.resumed, self._done, self._finished_before = (
                        int(old.get("n_episodes", 0)),
                        True,
                        True,
                    )
                    self._lock.release()
                    return
                if not overwrite:  # ... unless it was damaged since
                    raise DamagedStoreError(
                        f"{damage}; the store was complete but is damaged: pass --overwrite to write it again"
                    )
            else:
                self._resume(old)
                return
        replacing = prepare_store_output(self.path, overwrite=overwrite, inputs=inputs)
        self._dir = make_temp_dir(self.path)
        self._attrs = {
            **DEFAULT_ATTRS,
            **(attrs or {}),
            "format": STORE_FORMAT,
            "version": STORE_VERSION,
            "complete": False,
            "source_codes": list(SOURCE_CODES),
        }
        if self.durable:
            self._attrs["plan"] = self.plan
        self._n_points: int | None = None
        self._rows = 0
        self._meta = {name: [] for name in META_ARRAYS}
        self._infos: list[dict] = []
        self._manifest: dict[str, list] = {}
        self._arrays: dict[str, ChunkedArray] = {}
        self._edge: dict[str, np.ndarray] = {}
        for group in ("", "data", "meta"):
            write_group(self._dir / group)
        self._commit()
        if self.durable:  # the store appears at ``path`` with its first record, never without one
            if replacing:
                move_aside(self.path)
            os.replace(self._dir, self.path)
            self._dir = self.path

    # -- state -----------------------------------------------------------------------------------
    def _record(self) -> dict:
        rec = {**self._attrs, "rows": self._rows, "n_episodes": len(self._infos)}
        rec.update(episodes=self._meta, episode_info=self._infos, chunks=self._manifest)
        if self._n_points is not None:
            rec["n_points"] = self._n_points
        if self._pending:
            rec["pending"] = self._pending
        return rec

    def _commit(self) -> None:
        atomic_write_json(self._dir / ".zattrs", self._record())

    def _resume(self, rec: dict) -> None:
        """Continue an interrupted durable store from its last committed episode."""
        self._dir = self.path
        for tmp in self._dir.rglob(".*.tmp"):  # what a killed atomic write left behind
            if tmp.is_file():
                tmp.unlink(missing_ok=True)
        keys = ("rows", "n_episodes", "episodes", "episode_info", "chunks", "pending", "n_points")
        self._attrs = {k: v for k, v in rec.items() if k not in keys}
        self._rows = int(rec.get("rows", 0))
        self._meta = {name: list(rec["episodes"][name]) for name in META_ARRAYS}
        self._infos = list(rec["episode_info"])
        self._n_points = rec.get("n_points")
        pending = rec.get("pending") or {}
        self._manifest, self._arrays, self._edge = {}, {}, {}
        if self._n_points is not None:
            for name in DATA_ARRAYS:
                arr = ChunkedArray(self._dir, name)
                n = arr.n_chunks(self._rows)
                self._manifest[name] = [list(c) for c in rec["chunks"][name][:n]]
                self._arrays[name] = arr
                keep = self._rows - (self._rows // arr.chunk_rows) * arr.chunk_rows
                self._edge[name] = arr.read_rows(
                    self._rows - keep, self._rows, self._manifest[name], pending.get(name)
                )
        self.resumed = len(self._infos)
        self._pending = {}
        self._commit()

    def _create_arrays(self, n_points: int) -> None:
        for name, (row_shape, chunk_rows, dtype) in DATA_ARRAYS.items():
            shape = tuple(n_points if v == "N" else v for v in row_shape)
            create_array(self._dir / name, shape, chunk_rows, dtype)
            self._arrays[name] = ChunkedArray(self._dir, name)
            self._manifest[name] = []
            self._edge[name] = np.empty((0, *shape), dtype=dtype)

    # -- writing ---------------------------------------------------------------------------------
    def add(self, ep: Episode) -> None:
        """Append one episode (its T+1 clouds, T actions and meta); durable writers commit it."""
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
                f"episode {len(self._infos)}: clouds have {n} points, the store holds {self._n_points}"
            )
        t = ep.length
        if t < 1:
            raise ValueError(f"episode {len(self._infos)}: needs at least one action")
        valid = np.ones(t + 1, dtype=bool)
        valid[-1] = False
        state = np.empty((t + 1, 8), dtype=np.float32)
        state[0] = HOME_ACTION
        state[1:, :7] = ep.actions
        state[1:, 7] = -1.0
        values = {
            "data/point_cloud": ep.clouds,
            "data/action": np.concatenate([ep.actions, ep.actions[-1:]], axis=0),
            "data/action_valid": valid,
            "data/state": state,
        }
        r1 = self._rows + t + 1
        encoded: dict[str, dict[int, bytes]] = {}
        for name, v in values.items():
            arr = self._arrays[name]
            buf = np.concatenate([self._edge[name], np.asarray(v, dtype=arr.dtype)])
            i0, c = self._rows // arr.chunk_rows, arr.chunk_rows
            encoded[name] = {i0 + j // c: arr.encode(buf[j : j + c]) for j in range(0, len(buf), c)}
            self._edge[name] = buf[len(buf) - (r1 % c) :] if r1 % c else buf[:0]
        if self.durable:  # chunks holding committed rows may be replaced: accept both versions
            self._pending = {
                name: {str(i): checksum(d) for i, d in chunks.items() if i < len(self._manifest[name])}
                for name, chunks in encoded.items()
            }
            self._commit()
        for name, chunks in encoded.items():
            arr, man = self._arrays[name], self._manifest[name]
            for i, data in chunks.items():
                arr.write_encoded(i, data, atomic=self.durable)
                entry = checksum(data)
                if i < len(man):
                    man[i] = entry
                else:
                    man.append(entry)
        self._rows = r1
        self._meta["episode_ends"].append(r1)
        self._meta["initial_height_m"].append(float(ep.initial_height_m))
        self._meta["goal_diameter_m"].append(float(ep.goal_diameter_m))
        self._meta["seed"].append(int(ep.seed))
        self._meta["source_code"].append(SOURCE_CODES.index(ep.source))
        self._infos.append(_normalised(ep.info))
        self._pending = {}
        if self.durable:
            self._commit()

    def finish(self) -> Path:
        """Write the meta arrays, mark complete, and put the store in place (replacing an old one)."""
        if self._finished_before:
            return self.path
        if self._done:
            raise RuntimeError(f"{self.path}: writer already finished or aborted")
        if not self._infos:
            self.abort()
            raise ValueError(f"{self.path}: no episodes were added; refusing to write an empty store")
        for arr in self._arrays.values():  # zarr's shapes; the record holds the rows until now
            arr.set_rows(self._rows)
        for name, dtype in META_ARRAYS.items():
            values = np.asarray(self._meta[name], dtype=dtype)
            create_array(self._dir / "meta" / name, (), len(values), dtype)
            arr = ChunkedArray(self._dir, f"meta/{name}")
            self._manifest[f"meta/{name}"] = [arr.write_chunk(0, values)]
            arr.set_rows(len(values))
        self._attrs["complete"] = True
        self._commit()
        self._done = True
        try:
            if self.durable:
                remove_moved_aside(self.path)
            else:
                install_dir(self._dir, self.path)
        finally:
            self._lock.release()
        return self.path

    def abort(self) -> None:
        """Stop: an atomic writer removes its temporary folder; a durable one keeps what it committed."""
        self._done = True
        if not self.durable and not self._finished_before:
            shutil.rmtree(self._dir, ignore_errors=True)
        self._lock.release()

    def __len__(self) -> int:
        return self.resumed if self._finished_before else len(self._infos)

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None and not self._done:
            self.finish()
        elif not self._done:
            self.abort()
        return False


def write_episodes(
    path,
    episodes: Iterable[Episode],
    attrs: dict | None = None,
    progress: bool = False,
    overwrite: bool = True,
    inputs=(),
) -> Path:
    """Write ``episodes`` to a new store at ``path`` atomically; returns ``path``.

    ``overwrite`` (default True) replaces only an existing PinchBot episode store.
    """
    items = episodes
    if progress:
        from tqdm import tqdm

        items = tqdm(episodes, desc=f"writing {Path(path).name}", unit="episode")
    writer = EpisodeStoreWriter(path, attrs=attrs, overwrite=overwrite, inputs=inputs)
    try:
        for ep in items:
            writer.add(ep)
    except BaseException:
        writer.abort()
        raise
    return writer.finish()


__all__ = ["EpisodeStoreWriter", "IncompleteStoreError", "write_episodes"]
