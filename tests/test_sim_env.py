"""The PinchPot-v0 environment, the scripted demonstrator and the simulator's commands."""

import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import pinchbot  # noqa: F401  (registers PinchPot-v0)
from pinchbot.frames import HOME_ACTION
from pinchbot.metrics import bowl_diameter
from pinchbot.sim.demonstrator import demonstrate


@pytest.mark.parametrize("height_cm", [5, 8])
@pytest.mark.parametrize("diameter_cm", [7, 8, 10, 12])
def test_demonstrator_reaches_the_requested_diameter(height_cm, diameter_cm):
    ep = demonstrate(height_cm / 100, diameter_cm / 100, seed=11 + diameter_cm, n_points=2048)
    assert 21 <= ep.length <= 31
    assert abs(bowl_diameter(ep.clouds[-1]) - diameter_cm / 100) <= 0.003
    assert not ep.info["torn"]


def test_volume_is_conserved_over_a_demonstrator_episode():
    from pinchbot.sim.demonstrator import Demonstrator
    from pinchbot.sim.world import ClayWorld

    world = ClayWorld()
    ep = Demonstrator().demonstrate(0.07, 0.10, seed=4, n_points=256, world=world)
    assert abs(world.volume_m3() - world.config.volume_m3) / world.config.volume_m3 < 0.01
    assert ep.length >= 21


def test_same_seed_same_demonstration_other_seed_another():
    a = demonstrate(0.06, 0.09, seed=5, n_points=256)
    b = demonstrate(0.06, 0.09, seed=5, n_points=256)
    c = demonstrate(0.06, 0.09, seed=6, n_points=256)
    assert np.array_equal(a.actions, b.actions) and np.array_equal(a.clouds, b.clouds)
    assert a.actions.shape != c.actions.shape or not np.allclose(a.actions, c.actions)
    # a human-like variety: different start angle or direction around the wall
    assert not np.allclose(a.actions[0, 5], c.actions[0, 5], atol=5.0)


def test_pinchpot_env_passes_the_gymnasium_checker():
    env = gym.make("PinchPot-v0")
    check_env(env.unwrapped, skip_render_check=True)


def test_env_observation_termination_and_clipping():
    env = gym.make("PinchPot-v0", max_steps=3).unwrapped
    obs, _ = env.reset(seed=0, options={"height_m": 0.05, "goal_diameter_m": 0.08})
    assert obs["point_cloud"].shape == (2048, 3) and obs["goal"].shape == (2048, 3)
    assert np.array_equal(obs["agent_pos"], HOME_ACTION)
    far = np.array([0.9, 0.0, 0.13, 0.0, 0.0, 0.0, 0.01, -1.0])
    obs, _, term, trunc, info = env.step(far)
    assert info["clipped"] and "x_m" in info["clipped_dims"] and not term and not trunc
    assert obs["agent_pos"][0] == pytest.approx(0.80)
    with pytest.raises(ValueError, match="NaN"):
        env.step(np.full(8, np.nan))
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros(7))
    _, _, term, _, _ = env.step(np.concatenate([far[:7], [1.0]]))
    assert term
    env.reset(seed=0)
    for _ in range(2):
        _, _, term, trunc, _ = env.step(far)
    _, _, term, trunc, info = env.step(far)
    assert trunc and not term and info["n_actions"] == 3


def test_env_reset_is_seeded():
    env = gym.make("PinchPot-v0").unwrapped
    a, _ = env.reset(seed=3)
    b, _ = env.reset(seed=3)
    c, _ = env.reset(seed=4)
    assert np.array_equal(a["point_cloud"], b["point_cloud"])
    assert not np.array_equal(a["point_cloud"], c["point_cloud"])


def test_collect_and_render_commands(tmp_path):
    out = tmp_path / "demos.zarr"
    run = [sys.executable, "-m", "pinchbot.cli"]
    subprocess.run(
        run
        + [
            "collect",
            "--episodes",
            "2",
            "--out",
            str(out),
            "--seed",
            "3",
            "--diameters",
            "8,11",
            "--heights",
            "5,7",
        ],
        check=True,
        capture_output=True,
    )
    from pinchbot.data.store import read_episodes

    eps = read_episodes(out)
    assert [round(e.goal_diameter_m, 3) for e in eps] == [0.08, 0.11] and [e.seed for e in eps] == [3, 4]
    subprocess.run(
        run + ["render", str(out), "--episode", "1", "--out", str(tmp_path / "png")],
        check=True,
        capture_output=True,
    )
    pngs = sorted(p.name for p in (tmp_path / "png").glob("*.png"))
    assert len(pngs) == 2 and all((tmp_path / "png" / p).stat().st_size > 10_000 for p in pngs)
    bad = subprocess.run(
        run + ["collect", "--episodes", "1", "--out", str(tmp_path / "x.zarr"), "--diameters", "20"],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "diameters" in bad.stderr
