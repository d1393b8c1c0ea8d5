"""LeRobot v3.0 export and import: the store comes back bit-identical, the layout is LeRobot's."""

from __future__ import annotations

import json

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from pinchbot.cli import main as cli_main
from pinchbot.data.lerobot import LeRobotFormatError, export_lerobot, import_lerobot, read_lerobot
from pinchbot.data.store import EpisodeStore
from pinchbot.data.store_writer import write_episodes
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.metrics import bowl_diameter

N = 48


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    eps = [
        synthetic_episode(3, N, seed=0),
        synthetic_episode(5, N, seed=1, height_m=0.07, diameter_m=0.08),
        synthetic_episode(2, N, seed=2),
    ]
    eps[1].source, eps[1].info = "real", {"operator": "a", "note": [1, 2.5]}
    path = tmp_path_factory.mktemp("lerobot") / "demos.zarr"
    return write_episodes(path, eps, attrs={"observation": "cameras"})


def _files(root):
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("data_file_mb", [100, 0.001])
def test_a_store_exported_to_lerobot_and_imported_back_is_bit_identical(store, tmp_path, data_file_mb):
    export_lerobot(store, tmp_path / "lr", data_file_mb=data_file_mb)
    files = sorted((tmp_path / "lr" / "data").rglob("*.parquet"))
    assert len(files) == (1 if data_file_mb == 100 else 3)  # a file per episode past the size limit
    import_lerobot(tmp_path / "lr", tmp_path / "back.zarr")
    a, b = _files(store), _files(tmp_path / "back.zarr")
    assert a.keys() == b.keys() and all(a[k] == b[k] for k in a), [k for k in a if a[k] != b.get(k)]


def test_the_export_has_the_lerobot_v30_layout_field_by_field(store, tmp_path):
    out = tmp_path / "lr"
    assert cli_main(["dataset", "export", str(store), "--format", "lerobot", "--out", str(out)]) == 0
    for name in ("meta/info.json", "meta/stats.json", "meta/tasks.parquet"):
        assert (out / name).is_file(), name
    assert (out / "meta/episodes/chunk-000/file-000.parquet").is_file()
    assert (out / "data/chunk-000/file-000.parquet").is_file()
    info = json.loads((out / "meta/info.json").read_text())
    frames = 4 + 6 + 3
    assert info["codebase_version"] == "v3.0" and info["fps"] == 1
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (3, frames, 2)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] is None and info["splits"] == {"train": "0:3"}
    assert info["chunks_size"] == 1000 and info["data_files_size_in_mb"] == 100
    features = info["features"]
    expected = {
        "observation.pointcloud": ("float32", [N, 3]),
        "observation.state": ("float32", [8]),
        "action": ("float32", [7]),
        "action_valid": ("bool", [1]),
        "timestamp": ("float32", [1]),
        "frame_index": ("int64", [1]),
        "episode_index": ("int64", [1]),
        "index": ("int64", [1]),
        "task_index": ("int64", [1]),
    }
    assert {k: (v["dtype"], v["shape"]) for k, v in features.items()} == expected
    assert all("names" in v for v in features.values())
    assert features["action"]["names"] == ["x_m", "y_m", "z_m", "rx_deg", "ry_deg", "rz_deg", "d_m"]

    # data parquet: Hugging Face datasets' storage of each feature, columns in the features' order
    data = pq.read_table(out / "data/chunk-000/file-000.parquet")
    s = data.schema
    assert s.names == list(expected)
    cloud = s.field("observation.pointcloud").type
    assert cloud == pa.list_(pa.list_(pa.float32()))  # Array2D's storage (no datasets import here)
    assert s.field("observation.state").type == pa.list_(pa.float32(), 8)
    assert s.field("action").type == pa.list_(pa.float32(), 7)
    assert s.field("action_valid").type == pa.bool_() and s.field("timestamp").type == pa.float32()
    assert all(s.field(k).type == pa.int64() for k in ("frame_index", "episode_index", "index", "task_index"))
    hf = json.loads(s.metadata[b"huggingface"])["info"]["features"]
    assert hf["observation.pointcloud"] == {"shape": [N, 3], "dtype": "float32", "_type": "Array2D"}
    assert hf["action"] == {"feature": {"dtype": "float32", "_type": "Value"}, "length": 7, "_type": "List"}
    meta = s.field("observation.pointcloud").metadata or {}
    arrow_schema = pq.ParquetFile(out / "data/chunk-000/file-000.parquet").schema_arrow
    ext = arrow_schema.field("observation.pointcloud").metadata or meta
    assert ext[b"ARROW:extension:name"] == b"datasets.features.features.Array2DExtensionType"
    assert data.column("index").to_pylist() == list(range(frames))
    assert data.column("frame_index").to_pylist()[:5] == [0, 1, 2, 3, 0]
    assert data.column("action_valid").to_pylist()[:5] == [True, True, True, False, True]
    ep0 = EpisodeStore(store).episode(0)
    clouds = np.asarray(data.column("observation.pointcloud").to_pylist()[:4], np.float32)
    assert np.array_equal(clouds, ep0.clouds)

    # episodes parquet: LeRobot's columns (frame range, data file, per-episode stats) and PinchBot's meta
    eps = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(e["episode_index"], e["length"]) for e in eps] == [(0, 4), (1, 6), (2, 3)]
    assert [(e["dataset_from_index"], e["dataset_to_index"]) for e in eps] == [(0, 4), (4, 10), (10, 13)]
    for e in eps:
        assert (e["data/chunk_index"], e["data/file_index"]) == (0, 0)
        assert (e["meta/episodes/chunk_index"], e["meta/episodes/file_index"]) == (0, 0)
        assert len(e["stats/observation.pointcloud/mean"]) == 3 and len(e["stats/action/q99"]) == 7
    assert eps[1]["goal_diameter_m"] == 0.08 and eps[1]["source"] == "real" and eps[1]["seed"] == 1
    assert "8.0 cm" in eps[1]["tasks"][0]
    # tasks parquet: pandas' layout of DataFrame({"task_index": ...}, index=task text)
    tasks = pq.read_table(out / "meta/tasks.parquet")
    assert tasks.column("task_index").to_pylist() == [0, 1]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    assert tasks.column("__index_level_0__").to_pylist()[1] == eps[1]["tasks"][0]


def test_point_cloud_statistics_are_per_coordinate_and_action_statistics_skip_the_final_frame(
    store, tmp_path
):
    export_lerobot(store, tmp_path / "lr")
    stats = json.loads((tmp_path / "lr/meta/stats.json").read_text())
    eps = EpisodeStore(store).episodes()
    points = np.concatenate([e.clouds.reshape(-1, 3) for e in eps]).astype(np.float64)
    cloud = stats["observation.pointcloud"]
    assert np.allclose(cloud["mean"], points.mean(0)) and np.allclose(cloud["std"], points.std(0))
    assert np.allclose(cloud["min"], points.min(0)) and cloud["count"] == [len(points)]
    actions = np.concatenate([e.actions for e in eps]).astype(np.float64)
    assert np.allclose(stats["action"]["mean"], actions.mean(0)) and stats["action"]["count"] == [
        len(actions)
    ]
    assert set(cloud) == {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}


def test_a_lerobot_dataset_of_images_and_depth_without_point_clouds_is_refused_in_one_line(tmp_path, capsys):
    root = tmp_path / "rgbd"
    (root / "meta").mkdir(parents=True)
    features = {
        "observation.images.top": {"dtype": "video", "shape": [480, 640, 3], "names": None},
        "observation.images.depth": {"dtype": "image", "shape": [480, 640, 1], "names": None},
        "action": {"dtype": "float32", "shape": [7], "names": None},
    }
    (root / "meta/info.json").write_text(json.dumps({"codebase_version": "v3.0", "features": features}))
    assert cli_main(["import-lerobot", str(root), "--out", str(tmp_path / "x.zarr")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "no point clouds (observation.pointcloud)" in err
    assert "observation.images.top, observation.images.depth" in err
    assert not (tmp_path / "x.zarr").exists()
    (root / "meta/info.json").write_text(json.dumps({"codebase_version": "v2.1", "features": features}))
    with pytest.raises(LeRobotFormatError, match="only v3.0"):
        next(read_lerobot(root))


def test_a_point_cloud_dataset_without_pinchbots_columns_imports_with_the_goal_measured(store, tmp_path):
    root = tmp_path / "lr"
    export_lerobot(store, root)
    (root / "meta/pinchbot.json").unlink()  # a dataset another tool wrote: every frame has an action
    info = json.loads((root / "meta/info.json").read_text())
    del info["features"]["action_valid"]
    (root / "meta/info.json").write_text(json.dumps(info))
    data = root / "data/chunk-000/file-000.parquet"
    pq.write_table(pq.read_table(data).drop_columns(["action_valid"]), data)
    ep_file = root / "meta/episodes/chunk-000/file-000.parquet"
    pq.write_table(pq.read_table(ep_file).drop_columns(["goal_diameter_m", "seed", "info"]), ep_file)
    import_lerobot(root, tmp_path / "back.zarr")
    back, orig = EpisodeStore(tmp_path / "back.zarr"), EpisodeStore(store)
    for k in range(len(orig)):
        a, b = orig.episode(k), back.episode(k)
        assert np.array_equal(a.clouds, b.clouds) and np.array_equal(a.actions, b.actions)
        assert b.seed == -1 and b.goal_diameter_m == bowl_diameter(a.clouds[-1]) and "measured" in b.info
        assert b.initial_height_m == a.initial_height_m and b.source == a.source
