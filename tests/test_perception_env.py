"""Camera observations in PinchPot-v0 and in collected demonstrations."""

from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest

import pinchbot  # noqa: F401  (registers PinchPot-v0)
from pinchbot.cli import main
from pinchbot.data.episode import Episode
from pinchbot.data.store import EpisodeStore
from pinchbot.data.store_writer import write_episodes
from pinchbot.metrics import chamfer_mm
from pinchbot.perception.pipeline import fuse
from pinchbot.perception.recording import Recording
from pinchbot.perception.rig import default_rig
from pinchbot.pipeline.budgets import BUDGETS
from pinchbot.pipeline.experiments import Experiment
from pinchbot.sim.camera_episodes import observation_seed, observe_episode
from pinchbot.sim.cameras import surface_distance_m
from pinchbot.sim.demonstrator import demonstrate


def test_env_observes_through_the_cameras_and_reports_both_distances():
    env = gym.make("PinchPot-v0", observation="cameras").unwrapped
    goal = demonstrate(0.06, 0.08, seed=1).clouds[-1]
    obs, info = env.reset(seed=3, options={"goal_cloud": goal})
    assert info["observation"] == "cameras" and obs["point_cloud"].shape == (2048, 3)
    assert surface_distance_m(env.world, obs["point_cloud"]).mean() < 0.002
    true_before = env.world.sample_surface(2048, seed=0)
    action = np.array([0.655, -0.005, 0.105, 0.0, 0.0, 90.0, 0.012, -1.0])
    obs2, reward, _, _, info = env.step(action)
    assert info["observation"] == "cameras" and abs(info["cd_true_mm"] - info["cd_mm"]) < 2.0
    # The pinch's shape change on the true surface (what an oracle observation would measure):
    true_after = env.world.sample_surface(2048, seed=1)
    assert info["shape_change_true_mm"] == pytest.approx(chamfer_mm(true_before, true_after))
    assert info["cd_true_mm"] == pytest.approx(chamfer_mm(true_after, env._goal))
    assert reward == -info["cd_mm"]
    again = gym.make("PinchPot-v0", observation="cameras").unwrapped
    first, _ = again.reset(seed=3, options={"goal_cloud": goal})
    np.testing.assert_array_equal(first["point_cloud"], obs["point_cloud"])  # same seed, same observation


@pytest.mark.slow
def test_collect_with_camera_observations_records_it_and_keeps_the_actions(tmp_path, capsys):
    out = tmp_path / "cams.zarr"
    assert main(["collect", "--episodes", "1", "--diameters", "7", "--heights", "8", "--seed", "4",
                 "--observation", "cameras", "--out", str(out)]) == 0  # fmt: skip
    assert "cameras observations" in capsys.readouterr().out
    store = EpisodeStore(out)
    assert store.observation == "cameras" and store.summary()["observation"] == "cameras"
    ep, oracle = store.episode(0), demonstrate(0.08, 0.07, seed=4)
    np.testing.assert_array_equal(ep.actions, oracle.actions)
    assert ep.info["observation"] == "cameras"
    assert not np.array_equal(ep.clouds, oracle.clouds)
    # Camera clouds of the same states: about as close to the oracle ones as two oracle samplings (~4 mm).
    assert chamfer_mm(ep.clouds[-1], oracle.clouds[-1]) < 6.0


@pytest.fixture(scope="module")
def short_episode():
    """The first 3 pinches of a demonstration (4 states)."""
    full = demonstrate(0.06, 0.09, seed=2)
    return Episode(full.clouds[:4], full.actions[:3], 0.06, 0.09, seed=2)


def test_raw_frames_of_an_episode_are_kept_and_replay_and_the_viewer_resimulates_it(tmp_path, short_episode):
    ep = short_episode
    seen = observe_episode(ep, default_rig(), frames_dir=tmp_path / "frames")
    rec = Recording(tmp_path / "frames")
    assert len(rec) == 4
    # The stored frames replay to the camera clouds (to the 0.1 mm depth unit of the PNGs).
    replayed = fuse(rec.frames(3), rec.rig, seed=observation_seed(2, 3))
    assert chamfer_mm(replayed, seen.clouds[3]) < 0.5
    pytest.importorskip("rerun", reason="the viewer needs the [viz] extra")
    store = write_episodes(tmp_path / "eps.zarr", [ep])
    rrd = tmp_path / "ep.rrd"
    assert (
        main(
            ["view", str(store), "--max-steps", "2", "--out", str(rrd), "--frames-out", str(tmp_path / "f2")]
        )
        == 0
    )
    assert rrd.stat().st_size > 100_000 and len(Recording(tmp_path / "f2")) == 2


def test_a_camera_experiment_trains_on_its_demonstrations_seen_by_the_rig_one_mode_per_folder(
    tmp_path, short_episode
):
    ep = Episode(short_episode.clouds[:3], short_episode.actions[:2], 0.06, 0.09, seed=2)
    write_episodes(tmp_path / "data" / "demos.zarr", [ep])  # the demonstrations, as an oracle run keeps them
    cameras = Experiment(tmp_path, replace(BUDGETS["tiny"], observation="cameras"), workers=1)
    store = EpisodeStore(cameras.demos())
    assert store.observation == "cameras" and store.path.name == "demos-cameras.zarr"
    seen = store.episode(0)
    np.testing.assert_array_equal(seen.actions, ep.actions)
    np.testing.assert_array_equal(seen.clouds, observe_episode(ep, default_rig()).clouds)  # seeded
    # Policies and evaluations are cached by name: an oracle experiment may not reuse this folder.
    with pytest.raises(ValueError, match="holds results with cameras observations"):
        Experiment(tmp_path, BUDGETS["tiny"])
