"""The one rollout loop: goal handling, termination, action counting, projection in the loop."""

import gymnasium as gym
import numpy as np
import pytest

from pinchbot.control.projection import ProjectionConfig
from pinchbot.control.rollout import ReplayPolicy, RolloutConfig, rollout
from pinchbot.eval.runner import make_env
from pinchbot.frames import STAGE_CENTER_XY_M
from pinchbot.sim.demonstrator import demonstrate

NO_PROJECTION = ProjectionConfig(enabled=False)


class CountingEnv(gym.Wrapper):
    """Records every action the world actually executed."""

    def __init__(self, env):
        super().__init__(env)
        self.executed = []

    def reset(self, **kwargs):
        self.executed = []
        return self.env.reset(**kwargs)

    def step(self, action):
        self.executed.append(np.array(action, dtype=np.float64))
        return self.env.step(action)


ENV_SEED = 7


@pytest.fixture(scope="module")
def demo():
    """A demonstration with ENV_SEED: PinchPot-v0 seeds its world with the reset seed, as the demonstrator."""
    return demonstrate(height_m=0.06, diameter_m=0.09, seed=ENV_SEED)


@pytest.fixture(scope="module")
def env():
    return CountingEnv(make_env(100))


def test_replaying_a_demonstration_through_the_loop_ends_at_its_final_state(env, demo):
    result = rollout(
        env,
        ReplayPolicy(demo.actions),
        RolloutConfig(projection=NO_PROJECTION),
        seed=ENV_SEED,
        options={"height_m": demo.initial_height_m, "goal_cloud": demo.clouds[-1]},
    )
    assert result.stop_reason == "gamma"
    assert result.n_actions == demo.length == len(env.executed)
    # The same seeds give the very same clouds: every state of the demonstration, and the final one.
    np.testing.assert_array_equal(result.clouds, demo.clouds)
    np.testing.assert_array_equal(result.goal, demo.clouds[-1])
    assert result.final["cd_mm"] == 0.0 and result.final["emd_mm"] == 0.0
    np.testing.assert_allclose(result.actions[:, :7], demo.actions, atol=1e-6)


def _options(demo):
    return {"height_m": 0.06, "goal_cloud": demo.clouds[-1]}


def _endless(demo, n=6):
    """The demonstration's first n actions with gamma -1 throughout (never asks to stop)."""
    return np.concatenate([demo.actions[:n], -np.ones((n, 1))], axis=1)


def test_the_loop_stops_at_the_cap_and_counts_each_executed_action_once(env, demo):
    cfg = RolloutConfig(max_actions=3, projection=NO_PROJECTION)
    result = rollout(env, ReplayPolicy(_endless(demo)), cfg, seed=1, options=_options(demo))
    assert result.stop_reason == "cap"
    assert result.n_actions == 3 == len(env.executed) == len(result.steps)
    assert [s.step for s in result.steps] == [0, 1, 2]
    assert len(result.clouds) == 4


def test_the_loop_stops_on_gamma_above_the_threshold(env, demo):
    options = _options(demo)
    actions = _endless(demo)
    actions[2, 7] = 0.96
    result = rollout(
        env, ReplayPolicy(actions), RolloutConfig(projection=NO_PROJECTION), seed=1, options=options
    )
    assert result.stop_reason == "gamma" and result.n_actions == 3 == len(env.executed)
    # The loop owns the threshold: gamma 0.5 stops it at threshold 0.4, not at the default 0.95.
    actions[2, 7] = 0.5
    low = RolloutConfig(gamma_threshold=0.4, max_actions=5, projection=NO_PROJECTION)
    result = rollout(env, ReplayPolicy(actions), low, seed=1, options=options)
    assert result.stop_reason == "gamma" and result.n_actions == 3
    default = RolloutConfig(max_actions=5, projection=NO_PROJECTION)
    result = rollout(env, ReplayPolicy(actions), default, seed=1, options=options)
    assert result.stop_reason == "cap" and result.n_actions == 5 == len(env.executed)


def _centre_pinches(n=5):
    """Upright pinches at the stage centre: inside the bowl's circle at every step."""
    a = np.array([*STAGE_CENTER_XY_M, 0.11, 0.0, 0.0, 90.0, 0.012, -1.0])
    return np.tile(a, (n, 1))


def test_with_projection_off_the_loop_executes_the_raw_policy_actions(env, demo):
    actions = _centre_pinches()
    result = rollout(
        env,
        ReplayPolicy(actions),
        RolloutConfig(max_actions=5, projection=NO_PROJECTION),
        seed=2,
        options=_options(demo),
    )
    assert not any(s.projected for s in result.steps)
    np.testing.assert_allclose(np.stack(env.executed), actions, atol=1e-6)
    np.testing.assert_array_equal([s.raw_action for s in result.steps], [s.action for s in result.steps])


def test_with_projection_on_inside_actions_are_moved_from_the_start_step_on(env, demo):
    actions = _centre_pinches()
    cfg = RolloutConfig(max_actions=5, projection=ProjectionConfig(start_step=2))
    result = rollout(env, ReplayPolicy(actions), cfg, seed=2, options=_options(demo))
    fired = [s.projected for s in result.steps]
    assert fired == [False, False, True, True, True]
    executed = np.stack(env.executed)
    np.testing.assert_allclose(executed[:2], actions[:2], atol=1e-6)
    assert np.all(np.linalg.norm(executed[2:, :2] - actions[2:, :2], axis=1) > 0.005)
    np.testing.assert_allclose(executed[:, 2:], actions[:, 2:], atol=1e-6)
    np.testing.assert_allclose([s.raw_action for s in result.steps], actions)


def test_the_loop_rejects_a_malformed_policy_action(env, demo):
    class Bad:
        def reset(self):
            pass

        def select_action(self, obs):
            return np.zeros(7)

    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        rollout(env, Bad(), seed=0, options=_options(demo))
