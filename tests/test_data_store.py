"""Episode store: round trip, DP/DP3 replay-buffer layout, atomic and interrupted writes."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from pinchbot.data.episode import Episode
from pinchbot.data.store import EpisodeStore, IncompleteStoreError, read_episodes
from pinchbot.data.store_writer import EpisodeStoreWriter, write_episodes
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.frames import HOME_ACTION


@pytest.fixture(scope="module")
def episodes():
    eps = [
        synthetic_episode(n, n_points=512, seed=i, height_m=0.05 + 0.01 * i, diameter_m=0.08 + 0.01 * i)
        for i, n in enumerate((21, 26, 31))
    ]
    eps[1] = Episode(
        eps[1].clouds,
        eps[1].actions,
        eps[1].initial_height_m,
        eps[1].goal_diameter_m,
        seed=7,
        source="real",
        info={"operator": "A", "note": [1, 2]},
    )
    return eps


def test_round_trip_gives_identical_arrays_and_meta(tmp_path, episodes):
    path = write_episodes(tmp_path / "demo.zarr", episodes, attrs={"collected_by": "test"})
    back = read_episodes(path)
    assert len(back) == len(episodes)
    for a, b in zip(episodes, back):
        assert np.array_equal(a.clouds, b.clouds) and a.clouds.dtype == b.clouds.dtype
        assert np.array_equal(a.actions, b.actions)
        assert (a.initial_height_m, a.goal_diameter_m, a.seed, a.source) == (
            b.initial_height_m,
            b.goal_diameter_m,
            b.seed,
            b.source,
        )
    assert back[1].info == {"operator": "A", "note": [1, 2]}
    assert EpisodeStore(path).attrs["collected_by"] == "test"


def test_store_uses_the_replay_buffer_layout_readable_as_zarr_v2(tmp_path, episodes):
    import zarr

    path = write_episodes(tmp_path / "demo.zarr", episodes)
    assert (path / ".zgroup").exists() and (path / "data" / "point_cloud" / ".zarray").exists()
    root = zarr.open_group(str(path), mode="r", zarr_format=2)
    ends = root["meta/episode_ends"][:]
    assert ends.tolist() == np.cumsum([ep.length + 1 for ep in episodes]).tolist()
    # DP-style slicing of one episode by episode_ends gives its T+1 clouds; the final row is flagged.
    s, e = int(ends[0]), int(ends[1])
    assert np.array_equal(root["data/point_cloud"][s:e], episodes[1].clouds)
    valid = root["data/action_valid"][s:e]
    assert valid[:-1].all() and not valid[-1]
    assert np.array_equal(root["data/action"][s : e - 1], episodes[1].actions)
    state = root["data/state"][s:e]
    assert np.array_equal(state[0], HOME_ACTION) and np.array_equal(state[1:, :7], episodes[1].actions)
    assert root.attrs["units"]["point_cloud"] == "m"


def test_incremental_writer_shows_nothing_until_finish(tmp_path, episodes):
    path = tmp_path / "stream.zarr"
    writer = EpisodeStoreWriter(path)
    for ep in episodes:
        writer.add(ep)
        assert not path.exists()
    writer.finish()
    store = EpisodeStore(path)
    assert len(store) == 3 and store.summary()["lengths"] == [21, 26, 31]
    assert np.array_equal(store.episode(-1).actions, episodes[-1].actions)
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]


def test_writer_refuses_existing_store_and_mixed_point_counts(tmp_path, episodes):
    path = write_episodes(tmp_path / "a.zarr", episodes[:1])
    with pytest.raises(FileExistsError, match="a.zarr"):
        EpisodeStoreWriter(path)
    writer = EpisodeStoreWriter(tmp_path / "b.zarr")
    writer.add(episodes[0])
    with pytest.raises(ValueError, match="512"):
        writer.add(synthetic_episode(21, n_points=256))
    writer.abort()
    with pytest.raises(ValueError, match="no episodes"):
        write_episodes(tmp_path / "empty.zarr", [])
    assert not (tmp_path / "empty.zarr").exists()


def test_failed_write_keeps_the_old_store(tmp_path, episodes):
    path = write_episodes(tmp_path / "a.zarr", episodes[:1])

    def broken():
        yield episodes[1]
        raise RuntimeError("simulator crashed")

    with pytest.raises(RuntimeError):
        write_episodes(path, broken())
    assert len(EpisodeStore(path)) == 1


def test_interrupted_write_leaves_no_store_that_loads_as_complete(tmp_path):
    path = tmp_path / "killed.zarr"
    script = textwrap.dedent(f"""
        import sys, time
        from pinchbot.data.store_writer import EpisodeStoreWriter
        from pinchbot.data.synthetic import synthetic_episode
        w = EpisodeStoreWriter({str(path)!r})
        for k in range(10_000):
            w.add(synthetic_episode(21, n_points=512, seed=k))
            print("added", k, flush=True)
        w.finish()
    """)
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True, env=env)
    try:
        for _ in range(3):  # let it write a few episodes, then kill it mid-stream
            assert proc.stdout.readline().startswith("added")
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    with pytest.raises(FileNotFoundError):
        EpisodeStore(path)
    leftovers = [p for p in Path(tmp_path).iterdir() if p.name.startswith(".killed.zarr")]
    assert leftovers, "the writer should have been writing into a temporary sibling"
    for p in leftovers:
        with pytest.raises(IncompleteStoreError, match="incomplete"):
            EpisodeStore(p)


def test_simulator_demonstration_round_trips_through_the_store(tmp_path):
    demonstrator = pytest.importorskip("pinchbot.sim.demonstrator")
    ep = demonstrator.demonstrate(height_m=0.07, diameter_m=0.09, seed=1)
    back = read_episodes(write_episodes(tmp_path / "sim.zarr", [ep]))[0]
    assert np.array_equal(back.clouds, ep.clouds) and np.array_equal(back.actions, ep.actions)
    assert back.info == ep.info and back.source == "sim" and back.seed == ep.seed
