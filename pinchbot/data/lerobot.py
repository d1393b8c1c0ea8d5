"""LeRobot v3.0 datasets from and to episode stores, with the point cloud as a feature of its own.

``export_lerobot(STORE, DIR)`` writes the LeRobot ``codebase_version`` "v3.0" layout with pyarrow
(LeRobot itself is no dependency)::

    DIR/meta/info.json                               version, fps, features, totals, path templates
    DIR/meta/stats.json                              per-feature min / max / mean / std / count / q01..q99
    DIR/meta/tasks.parquet                           task text -> task_index (pandas' index layout)
    DIR/meta/episodes/chunk-000/file-000.parquet     one row per episode: length, tasks, frame range,
                                                     data file, per-episode stats, PinchBot's meta
    DIR/data/chunk-000/file-000.parquet              one row per frame (more files past ~100 MB)
    DIR/meta/pinchbot.json                           the store's own record (not LeRobot's): what a
                                                     round trip needs beyond the frames

A frame is one observed state of the store (``pinchbot.data.store``): an episode of T pinches has
T+1 frames, ``observation.pointcloud`` (N, 3) float32 [m] in the robot base frame, ``observation.state``
(8,) the previous action (HOME first), ``action`` (7,) ``[x, y, z, Rx, Ry, Rz, d]`` (m, deg) taken from
that state. The last frame is the final clay (the goal of a demonstration): it has no action, so its
``action`` repeats the last one and ``action_valid`` is False, as in the store. ``fps`` is 1 (one
frame per pinch: the pinches are not timed). The episodes table carries each episode's goal diameter,
initial height, seed, source and ``info``; its task text names the goal.

Statistics of the cloud are per coordinate, shape (3,), over every point of every frame: an
unordered cloud has no "point k", so per-point statistics (LeRobot's default for an array feature)
would mean nothing. Action statistics are over the frames that have one (``action_valid``).

``import_lerobot(DIR, STORE)`` reads such a dataset back (bit-identical for an export of this module)
or any v3.0 dataset whose frames hold ``observation.pointcloud`` and a 7-value ``action``; one made of
images or depth maps only is refused with a sentence saying so.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from pinchbot.data.episode import Episode
from pinchbot.data.store import DEFAULT_ATTRS, EpisodeStore
from pinchbot.data.store_writer import EpisodeStoreWriter
from pinchbot.frames import HOME_ACTION, STAGE_TOP_Z_M
from pinchbot.metrics import bowl_diameter
from pinchbot.utils.io import atomic_write_json, prepare_output, replace_output

CODEBASE_VERSION = "v3.0"
FPS = 1
ROBOT_TYPE = "franka"
CHUNKS_SIZE = 1000  # files per chunk folder (LeRobot's default)
DATA_FILE_MB = 100  # a data file is closed past this many MB of frames (LeRobot's default)
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
INFO, STATS, TASKS = "meta/info.json", "meta/stats.json", "meta/tasks.parquet"
PINCHBOT = "meta/pinchbot.json"  # this package's record; marks a folder --overwrite may replace
EXPORT_FORMAT = "pinchbot-lerobot"
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)  # LeRobot's q01 .. q99

POINTCLOUD, STATE, ACTION, ACTION_VALID = (
    "observation.pointcloud",
    "observation.state",
    "action",
    "action_valid",
)
# The store's record keys the writer computes itself (everything else is carried over verbatim).
COMPUTED_ATTRS = ("rows", "n_episodes", "episodes", "episode_info", "chunks", "pending", "n_points")
IMAGE_DTYPES = ("image", "video")


class LeRobotFormatError(ValueError):
    """The folder is not a LeRobot v3.0 dataset this package can read; the message says why."""


def task_text(goal_diameter_m: float, initial_height_m: float) -> str:
    return (
        f"pinch a clay cylinder {100 * initial_height_m:.1f} cm tall into a bowl "
        f"{100 * goal_diameter_m:.1f} cm across"
    )


def lerobot_features(n_points: int) -> dict:
    """``info.json``'s features: LeRobot's five index columns last, as LeRobot orders them."""
    names = DEFAULT_ATTRS["action_names"]
    return {
        POINTCLOUD: {"dtype": "float32", "shape": [n_points, 3], "names": ["point", "xyz_m"]},
        STATE: {"dtype": "float32", "shape": [8], "names": [*names, "gamma"]},
        ACTION: {"dtype": "float32", "shape": [7], "names": list(names)},
        ACTION_VALID: {"dtype": "bool", "shape": [1], "names": None},
        "timestamp": {"dtype": "float32", "shape": [1], "names": None},
        "frame_index": {"dtype": "int64", "shape": [1], "names": None},
        "episode_index": {"dtype": "int64", "shape": [1], "names": None},
        "index": {"dtype": "int64", "shape": [1], "names": None},
        "task_index": {"dtype": "int64", "shape": [1], "names": None},
    }


class HFArrayType(pa.ExtensionType):
    """Hugging Face ``datasets``' ``Array2D`` .. ``Array5D`` column type, by its name and parameters:
    nested lists tagged so that ``datasets`` (and so LeRobot) reads the column back as the array
    feature. Not registered with pyarrow: a reader without ``datasets`` sees the nested lists."""

    def __init__(self, shape: tuple, dtype: str):
        self.shape, self.value_type = tuple(shape), dtype
        storage = pa.from_numpy_dtype(np.dtype(dtype))
        for _ in shape:
            storage = pa.list_(storage)
        super().__init__(storage, f"datasets.features.features.Array{len(shape)}DExtensionType")

    def __arrow_ext_serialize__(self) -> bytes:
        return json.dumps((self.shape, self.value_type)).encode()

    @classmethod
    def __arrow_ext_deserialize__(cls, storage_type, serialized):
        shape, dtype = json.loads(serialized)
        return cls(tuple(shape), dtype)


def _arrow_type(ft: dict) -> pa.DataType:
    """The parquet column of a feature as Hugging Face ``datasets`` stores it: a value for shape (1,),
    a fixed-size list for a vector, an ``ArrayND`` extension of nested lists for an array."""
    value = pa.from_numpy_dtype(np.dtype(ft["dtype"]))
    shape = tuple(ft["shape"])
    if shape == (1,):
        return value
    if len(shape) == 1:
        return pa.list_(value, shape[0])
    return HFArrayType(shape, ft["dtype"])


def _hf_feature(ft: dict) -> dict:
    """The feature in ``datasets.Features.to_dict()`` form (the parquet's "huggingface" metadata)."""
    shape = tuple(ft["shape"])
    if shape == (1,):
        return {"dtype": ft["dtype"], "_type": "Value"}
    if len(shape) == 1:
        return {"feature": {"dtype": ft["dtype"], "_type": "Value"}, "length": shape[0], "_type": "List"}
    return {"shape": list(shape), "dtype": ft["dtype"], "_type": f"Array{len(shape)}D"}


def data_schema(features: dict) -> pa.Schema:
    hf = {"info": {"features": {k: _hf_feature(ft) for k, ft in features.items()}}}
    fields = [pa.field(k, _arrow_type(ft)) for k, ft in features.items()]
    return pa.schema(fields, metadata={"huggingface": json.dumps(hf)})


def _cloud_column(clouds: np.ndarray, type_: pa.DataType) -> pa.Array:
    """(T, N, 3) float32 -> the Array2D column, without going through Python objects."""
    t, n, _ = clouds.shape
    values = pa.array(np.ascontiguousarray(clouds, dtype=np.float32).reshape(-1))
    points = pa.ListArray.from_arrays(pa.array(np.arange(0, 3 * t * n + 1, 3, dtype=np.int32)), values)
    rows = pa.ListArray.from_arrays(pa.array(np.arange(0, t * n + 1, n, dtype=np.int32)), points)
    return pa.ExtensionArray.from_storage(type_, rows)


def _vector_column(rows: np.ndarray, width: int) -> pa.Array:
    return pa.FixedSizeListArray.from_arrays(pa.array(np.asarray(rows, np.float32).reshape(-1)), width)


def _stats(x: np.ndarray, count: int | None = None) -> dict:
    """LeRobot's statistics of samples ``x`` (S, D) along axis 0 (quantiles exact, not binned)."""
    x = np.asarray(x, dtype=np.float64)
    out = {
        "min": x.min(0),
        "max": x.max(0),
        "mean": x.mean(0),
        "std": x.std(0),
        "count": np.array([len(x) if count is None else count]),
    }
    for q, v in zip(QUANTILES, np.quantile(x, QUANTILES, axis=0)):
        out[f"q{round(100 * q):02d}"] = v
    return out


def _aggregate(parts: list[dict]) -> dict:
    """Dataset statistics from per-episode ones (LeRobot's rule: exact mean / std / min / max; the
    quantiles are the count-weighted means of the episodes' quantiles)."""
    counts = np.array([p["count"][0] for p in parts], dtype=np.float64)[:, None]
    means = np.stack([p["mean"] for p in parts])
    mean = (means * counts).sum(0) / counts.sum()
    var = ((np.stack([p["std"] for p in parts]) ** 2 + (means - mean) ** 2) * counts).sum(0) / counts.sum()
    out = {
        "min": np.min([p["min"] for p in parts], 0),
        "max": np.max([p["max"] for p in parts], 0),
        "mean": mean,
        "std": np.sqrt(var),
        "count": np.array([int(counts.sum())]),
    }
    for key in (k for k in parts[0] if k.startswith("q")):
        out[key] = (np.stack([p[key] for p in parts]) * counts).sum(0) / counts.sum()
    return out


def _episode_frames(ep: Episode, k: int, first_index: int, task_index: int) -> dict[str, np.ndarray]:
    """The store's rows of one episode as LeRobot frames (numpy, one entry per feature)."""
    t = ep.length
    state = np.empty((t + 1, 8), dtype=np.float32)
    state[0] = HOME_ACTION
    state[1:, :7] = ep.actions
    state[1:, 7] = -1.0
    frame = np.arange(t + 1, dtype=np.int64)
    return {
        POINTCLOUD: ep.clouds,
        STATE: state,
        ACTION: np.concatenate([ep.actions, ep.actions[-1:]]),
        ACTION_VALID: frame < t,
        "timestamp": (frame / FPS).astype(np.float32),
        "frame_index": frame,
        "episode_index": np.full(t + 1, k, dtype=np.int64),
        "index": first_index + frame,
        "task_index": np.full(t + 1, task_index, dtype=np.int64),
    }


def _frame_stats(frames: dict[str, np.ndarray]) -> dict[str, dict]:
    valid = frames[ACTION_VALID]
    out = {}
    for key, v in frames.items():
        if key == POINTCLOUD:
            out[key] = _stats(v.reshape(-1, 3))  # per coordinate, over every point of every frame
        elif key == ACTION:
            out[key] = _stats(v[valid])
        else:
            out[key] = _stats(np.asarray(v, dtype=np.float64).reshape(len(v), -1))
    return out


def _frames_table(frames: dict[str, np.ndarray], schema: pa.Schema) -> pa.Table:
    cols = []
    for f in schema:
        v = frames[f.name]
        if f.name == POINTCLOUD:
            cols.append(_cloud_column(v, f.type))
        elif pa.types.is_fixed_size_list(f.type):
            cols.append(_vector_column(v, f.type.list_size))
        else:
            cols.append(pa.array(v, type=f.type))
    return pa.Table.from_arrays(cols, schema=schema)


def _tasks_table(tasks: list[str]) -> pa.Table:
    """tasks.parquet as pandas writes ``DataFrame({"task_index": ...}, index=tasks)``: LeRobot reads
    it with ``pandas.read_parquet`` and looks tasks up by that index."""
    meta = {
        "index_columns": ["__index_level_0__"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": None,
                "field_name": "__index_level_0__",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    schema = pa.schema(
        [pa.field("task_index", pa.int64()), pa.field("__index_level_0__", pa.string())],
        metadata={"pandas": json.dumps(meta)},
    )
    return pa.Table.from_arrays(
        [pa.array(range(len(tasks)), pa.int64()), pa.array(tasks, pa.string())], schema=schema
    )


def _stats_json(stats: dict[str, dict]) -> dict:
    return {k: {s: np.asarray(v).tolist() for s, v in st.items()} for k, st in stats.items()}


class _DataFiles:
    """Frames appended episode by episode to data/chunk-C/file-F.parquet, a new file past the limit."""

    def __init__(self, root: Path, schema: pa.Schema, limit_mb: float):
        self.root, self.schema, self.limit = root, schema, limit_mb * 1024**2
        self.chunk, self.file, self.bytes, self.writer = 0, 0, 0, None

    def add(self, table: pa.Table) -> tuple[int, int]:
        if self.writer is not None and self.bytes + table.nbytes > self.limit:
            self.writer.close()
            self.writer, self.bytes = None, 0
            self.file += 1
            if self.file == CHUNKS_SIZE:
                self.chunk, self.file = self.chunk + 1, 0
        if self.writer is None:
            path = self.root / DATA_PATH.format(chunk_index=self.chunk, file_index=self.file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = pq.ParquetWriter(path, self.schema, compression="snappy")
        self.writer.write_table(table)
        self.bytes += table.nbytes
        return self.chunk, self.file

    def close(self) -> None:
        if self.writer is not None:
            self.writer.close()


def export_lerobot(
    store_path: str | Path, out_dir: str | Path, overwrite: bool = False, data_file_mb: float = DATA_FILE_MB
) -> dict:
    """Write the complete store at ``store_path`` as a LeRobot v3.0 dataset folder ``out_dir``
    (atomically: a temporary sibling renamed into place); returns ``info.json``'s content.

    ``overwrite`` replaces only a folder this function wrote (``meta/pinchbot.json`` marks it).
    """
    store = EpisodeStore(store_path)
    if not len(store):
        raise ValueError(f"{store_path}: the store holds no episode to export")
    prepare_output(
        out_dir,
        overwrite=overwrite,
        marker=(PINCHBOT, {"format": EXPORT_FORMAT}),
        inputs=(store_path,),
        allowed=("meta", "data"),
    )
    n_points = int(store.summary()["n_points"])
    features = lerobot_features(n_points)
    schema = data_schema(features)
    tasks: dict[str, int] = {}
    rows, ep_stats = [], []
    with replace_output(out_dir) as tmp:
        files = _DataFiles(tmp, schema, data_file_mb)
        try:
            index = 0
            for k in range(len(store)):
                ep = store.episode(k)
                text = task_text(ep.goal_diameter_m, ep.initial_height_m)
                task = tasks.setdefault(text, len(tasks))
                frames = _episode_frames(ep, k, index, task)
                chunk, file = files.add(_frames_table(frames, schema))
                stats = _frame_stats(frames)
                ep_stats.append(stats)
                rows.append(_episode_row(ep, k, index, chunk, file, stats, text))
                index += ep.length + 1
        finally:
            files.close()
        _write_episodes(tmp, rows)
        pq.write_table(_tasks_table(list(tasks)), tmp / TASKS)
        stats = {key: _aggregate([s[key] for s in ep_stats]) for key in features}
        atomic_write_json(tmp / STATS, _stats_json(stats))
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": ROBOT_TYPE,
            "total_episodes": len(store),
            "total_frames": index,
            "total_tasks": len(tasks),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": data_file_mb,
            "video_files_size_in_mb": 200,
            "fps": FPS,
            "splits": {"train": f"0:{len(store)}"},
            "data_path": DATA_PATH,
            "video_path": None,
            "features": features,
        }
        atomic_write_json(tmp / INFO, info)
        record = {k: v for k, v in store.attrs.items() if k not in COMPUTED_ATTRS}
        atomic_write_json(tmp / PINCHBOT, {"format": EXPORT_FORMAT, "version": 1, "store_attrs": record})
    return info


def _episode_row(ep: Episode, k: int, start: int, chunk: int, file: int, stats, task: str) -> dict:
    row = {
        "episode_index": k,
        "tasks": [task],
        "length": ep.length + 1,
        "data/chunk_index": chunk,
        "data/file_index": file,
        "dataset_from_index": start,
        "dataset_to_index": start + ep.length + 1,
    }
    for key, st in stats.items():
        for name, v in st.items():
            row[f"stats/{key}/{name}"] = np.asarray(v).tolist()
    row.update(
        {
            "meta/episodes/chunk_index": 0,
            "meta/episodes/file_index": 0,
            # PinchBot's per-episode meta (exact: float64 / int64, the info dict as JSON)
            "goal_diameter_m": float(ep.goal_diameter_m),
            "initial_height_m": float(ep.initial_height_m),
            "seed": int(ep.seed),
            "source": ep.source,
            "info": json.dumps(ep.info),
        }
    )
    return row


def _write_episodes(root: Path, rows: list[dict]) -> None:
    table = pa.Table.from_pylist(rows)
    path = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(table, path, compression="snappy")


# ------------------------------------------------------------------------------------------ import
def _read_json(path: Path, what: str) -> dict:
    try:
        obj = json.loads(path.read_text())
    except FileNotFoundError:
        raise LeRobotFormatError(f"{path.parent.parent}: not a LeRobot dataset (no {what})") from None
    except (OSError, ValueError) as e:
        raise LeRobotFormatError(f"{path}: not readable JSON ({e})") from e
    if not isinstance(obj, dict):
        raise LeRobotFormatError(f"{path}: expected a JSON object")
    return obj


def check_features(root: Path, info: dict) -> int:
    """Refuse a dataset this package cannot store (one line naming why); -> points per cloud."""
    version = str(info.get("codebase_version"))
    if version != CODEBASE_VERSION:
        raise LeRobotFormatError(
            f"{root}: LeRobot codebase_version {version}; only {CODEBASE_VERSION} is read (convert older "
            "datasets with LeRobot's convert_dataset_v21_to_v30 first)"
        )
    features = info.get("features")
    if not isinstance(features, dict):
        raise LeRobotFormatError(f"{root}: meta/info.json has no features")
    if POINTCLOUD not in features:
        visual = [k for k, ft in features.items() if ft.get("dtype") in IMAGE_DTYPES or "depth" in k]
        seen = f"it holds {', '.join(visual)} (images / depth) but" if visual else "it has"
        raise LeRobotFormatError(
            f"{root}: {seen} no point clouds ({POINTCLOUD}); PinchBot learns from point clouds: fuse the "
            f"RGB-D frames into clouds (pinchbot.perception) and store them as {POINTCLOUD} (N, 3) in metres"
        )
    shape = tuple(features[POINTCLOUD].get("shape", ()))
    if len(shape) != 2 or shape[1] != 3:
        raise LeRobotFormatError(f"{root}: {POINTCLOUD} must have shape (N, 3), got {shape}")
    if tuple(features.get(ACTION, {}).get("shape", ())) != (7,):
        raise LeRobotFormatError(
            f"{root}: needs an {ACTION} feature of 7 values [x, y, z, Rx, Ry, Rz, d] (m, deg), got "
            f"{features.get(ACTION, {}).get('shape')}"
        )
    return int(shape[0])


def _parquet_files(root: Path, folder: str) -> list[Path]:
    files = sorted((root / folder).glob("chunk-*/file-*.parquet"))
    if not files:
        raise LeRobotFormatError(f"{root}: no {folder}/chunk-*/file-*.parquet files")
    return files


def _read_table(path: Path, columns=None) -> pa.Table:
    try:
        return pq.read_table(path, columns=columns)
    except (OSError, pa.ArrowException) as e:
        raise LeRobotFormatError(f"{path}: not a readable parquet file with {columns} ({e})") from e


def _clouds(column: pa.ChunkedArray, n_points: int, path: Path) -> np.ndarray:
    """list<list<float>> (or fixed-size lists) of one file -> (frames, N, 3) float32, checked."""
    arr = column.combine_chunks()
    if isinstance(arr, pa.ExtensionArray):  # read where ``datasets`` registered its Array2D type
        arr = arr.storage
    rows = len(arr)
    values = arr.flatten().flatten().to_numpy(zero_copy_only=False)
    if values.size != rows * n_points * 3:
        raise LeRobotFormatError(f"{path}: {POINTCLOUD} rows are not all ({n_points}, 3) clouds")
    return values.astype(np.float32, copy=False).reshape(rows, n_points, 3)


def _vectors(column: pa.ChunkedArray, width: int, name: str, path: Path) -> np.ndarray:
    values = column.combine_chunks().flatten().to_numpy(zero_copy_only=False)
    if values.size != len(column) * width:
        raise LeRobotFormatError(f"{path}: {name} rows are not all of {width} values")
    return values.astype(np.float32, copy=False).reshape(len(column), width)


def _episode_meta(root: Path) -> list[dict]:
    rows = []
    for path in _parquet_files(root, "meta/episodes"):
        rows += _read_table(path).to_pylist()
    for key in ("episode_index", "dataset_from_index", "dataset_to_index"):
        if rows and key not in rows[0]:
            raise LeRobotFormatError(f"{root}: meta/episodes has no {key} column")
    return sorted(rows, key=lambda r: r["episode_index"])


def _frames_by_episode(root: Path, n_points: int, has_valid: bool) -> Iterator[tuple[int, dict]]:
    """(episode_index, {cloud, action, valid}) for every episode, file by file, frames in order."""
    cols = [POINTCLOUD, ACTION, "episode_index", "frame_index"] + ([ACTION_VALID] if has_valid else [])
    for path in _parquet_files(root, "data"):
        t = _read_table(path, cols)
        clouds = _clouds(t.column(POINTCLOUD), n_points, path)
        actions = _vectors(t.column(ACTION), 7, ACTION, path)
        episode = t.column("episode_index").to_numpy()
        frame = t.column("frame_index").to_numpy()
        valid = t.column(ACTION_VALID).to_numpy(zero_copy_only=False) if has_valid else None
        for k in np.unique(episode):
            sel = np.flatnonzero(episode == k)
            sel = sel[np.argsort(frame[sel], kind="stable")]
            yield (
                int(k),
                {
                    "clouds": clouds[sel],
                    "actions": actions[sel],
                    "valid": None if valid is None else valid[sel],
                },
            )


def _episode(k: int, frames: dict, meta: dict, source: str, root: Path) -> Episode:
    clouds, actions, valid = frames["clouds"], frames["actions"], frames["valid"]
    if len(clouds) < 2:
        raise LeRobotFormatError(f"{root}: episode {k} has {len(clouds)} frame; needs at least 2")
    if valid is not None and (valid[-1] or not valid[:-1].all()):
        raise LeRobotFormatError(f"{root}: episode {k}: {ACTION_VALID} must be False on the last frame only")
    # Without action_valid every frame has an action; the last one led to no frame, so it is dropped.
    goal = meta.get("goal_diameter_m")
    height = meta.get("initial_height_m")
    info = json.loads(meta["info"]) if isinstance(meta.get("info"), str) else {}
    if goal is None or height is None:
        info.setdefault("measured", "goal diameter of the last cloud, initial height of the first")
    return Episode(
        clouds=clouds,
        actions=actions[:-1],
        initial_height_m=float(height)
        if height is not None
        else float(clouds[0][:, 2].max() - STAGE_TOP_Z_M),
        goal_diameter_m=float(goal) if goal is not None else bowl_diameter(clouds[-1]),
        seed=int(meta.get("seed", -1)),
        source=str(meta.get("source", source)),
        info=info,
    )


def read_lerobot(root: str | Path, source: str = "real") -> Iterator[Episode]:
    """The episodes of a LeRobot v3.0 point-cloud dataset, in episode order (``source`` where the
    dataset does not say)."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"{root}: no such LeRobot dataset folder")
    info = _read_json(root / INFO, INFO)
    n_points = check_features(root, info)
    meta = {int(r["episode_index"]): r for r in _episode_meta(root)}
    has_valid = ACTION_VALID in info["features"]
    seen = []
    for k, frames in _frames_by_episode(root, n_points, has_valid):
        if k not in meta:
            raise LeRobotFormatError(f"{root}: frames of episode {k} but no row for it in meta/episodes")
        if seen and k <= seen[-1]:
            raise LeRobotFormatError(f"{root}: episode {k}'s frames are not in episode order")
        want = int(meta[k]["dataset_to_index"]) - int(meta[k]["dataset_from_index"])
        if len(frames["clouds"]) != want:
            raise LeRobotFormatError(
                f"{root}: episode {k} has {len(frames['clouds'])} frames, meta says {want}"
            )
        seen.append(k)
        yield _episode(k, frames, meta[k], source, root)
    if len(seen) != len(meta):
        missing = sorted(set(meta) - set(seen))[:5]
        raise LeRobotFormatError(f"{root}: no frames for episodes {missing} listed in meta/episodes")


def import_lerobot(root: str | Path, out: str | Path, overwrite: bool = False, source: str = "real") -> Path:
    """Write the LeRobot v3.0 dataset ``root`` as an episode store ``out`` (atomically); -> ``out``.

    An export of :func:`export_lerobot` comes back bit-identical to the store it was made from (its
    ``meta/pinchbot.json`` carries the store's record)."""
    root = Path(root)
    extra = root / PINCHBOT
    attrs = None
    if extra.exists():
        attrs = _read_json(extra, PINCHBOT).get("store_attrs")
    episodes = read_lerobot(root, source)  # checks the layout before anything is written
    first = next(episodes, None)
    if first is None:
        raise LeRobotFormatError(f"{root}: the dataset holds no episode")
    writer = EpisodeStoreWriter(out, attrs=attrs, overwrite=overwrite, inputs=(root,))
    try:
        writer.add(first)
        for ep in episodes:
            writer.add(ep)
    except BaseException:
        writer.abort()
        raise
    return writer.finish()


__all__ = ["LeRobotFormatError", "export_lerobot", "import_lerobot", "lerobot_features", "read_lerobot"]
