"""Latent-noise steering: the SAC actor picks the frozen policy's DDIM noise; runs resume exactly."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from tiny_configs import CLOSED_LOOP_POLICY

from pinchbot.control.rollout import RolloutConfig, rollout
from pinchbot.frames import HOME_ACTION
from pinchbot.policy.loading import load_policy
from pinchbot.policy.steered import SteeredPolicy
from pinchbot.sim.demonstrator import demonstrate
from pinchbot.sim.env import PinchPotEnv
from pinchbot.utils.checkpoint import load_weights

pytest.importorskip("stable_baselines3")

from pinchbot.steer.train import SteerConfig, steer  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# Overrides of the CLI and the same SteerConfig: 2 transitions per episode, a checkpoint after each.
STEER_ARGS = {
    "heights_m": [0.06],
    "goal_variants": 1,
    "steps": 14,
    "learning_starts": 4,
    "batch_size": 4,
    "net_arch": [16, 16],
    "checkpoint_every": 1,
}
ROLLOUT = RolloutConfig(max_actions=8)


def _cfg(**kw) -> SteerConfig:
    return SteerConfig(goals_cm=(6.0,), rollout=ROLLOUT, **{**STEER_ARGS, **kw})


@pytest.fixture(scope="module")
def base_run(tmp_path_factory):
    from pinchbot.config import load_config
    from pinchbot.policy.train import TrainConfig, train_policy

    eps = [demonstrate(0.06, 0.08, seed=1)]
    cfg = load_config(TrainConfig, None, CLOSED_LOOP_POLICY)
    return train_policy(cfg, eps, tmp_path_factory.mktemp("base") / "run", progress=False)


@pytest.fixture(scope="module")
def steered_run(base_run, tmp_path_factory):
    out = tmp_path_factory.mktemp("steer") / "a"
    steer(base_run, out, _cfg(), progress=lambda s: None)
    return out


def test_the_demonstrator_makes_6cm_goals_only_when_extrapolating_and_they_are_smaller_than_7cm():
    with pytest.raises(ValueError, match="bowl diameter"):
        demonstrate(0.065, 0.06, seed=3)
    from pinchbot.metrics import bowl_diameter_mm

    six = bowl_diameter_mm(demonstrate(0.065, 0.06, seed=3, extrapolate=True).clouds[-1])
    seven = bowl_diameter_mm(demonstrate(0.065, 0.07, seed=3).clouds[-1])
    assert six < seven - 3.0


def test_ddim_sampling_from_given_noise_equals_sampling_from_the_generator_that_drew_it(base_run):
    policy = load_policy(base_run)
    cond = torch.randn(1, policy.model.cond_dim, generator=torch.Generator().manual_seed(0))
    shape = (1, policy.horizon, 8)
    noise = torch.randn(shape, generator=torch.Generator().manual_seed(5))
    from_gen = policy.model.sample(cond, policy.scheduler, torch.Generator().manual_seed(5))
    from_noise = policy.model.sample(cond, policy.scheduler, None, noise=noise)
    other = policy.model.sample(cond, policy.scheduler, None, noise=-noise)
    assert torch.equal(from_gen, from_noise)
    assert not torch.allclose(from_noise, other)
    with pytest.raises(ValueError, match="noise must have shape"):
        policy.model.sample(cond, policy.scheduler, None, noise=noise[:, :3])


def test_the_onnx_decoder_computes_the_eager_unets_chunks_and_without_onnx_runtime_decode_is_eager(
    base_run, monkeypatch
):
    from pinchbot.policy.steered import OnnxUNet, steered_from_base

    pytest.importorskip("onnxruntime")
    policy = steered_from_base(load_policy(base_run), None, max_sigma=1.5)
    assert isinstance(policy.decoder(), OnnxUNet)
    gen = torch.Generator().manual_seed(3)
    for _ in range(3):
        cond = torch.randn(1, policy.obs_dim, generator=gen)
        action = torch.rand(1, policy.horizon, 8, generator=gen) * 2 - 1
        noise = 1.5 * action
        eager = policy.model.sample(cond, policy.scheduler, None, noise=noise)
        onnx = policy.model.sample(cond, policy.scheduler, None, noise=noise, unet=policy.decoder())
        assert not torch.equal(eager, noise) and onnx.shape == eager.shape
        torch.testing.assert_close(onnx, eager, atol=2e-5, rtol=0)
        chunk = policy.decode(cond[0].numpy(), action.reshape(-1).numpy(), {"agent_pos": HOME_ACTION})
        np.testing.assert_array_equal(chunk, policy.normalizer.unnormalize_action(onnx[0].double().numpy()))
    # Without ONNX Runtime the decode is the eager U-Net's, bit for bit.
    monkeypatch.setitem(sys.modules, "onnxruntime", None)
    plain = steered_from_base(load_policy(base_run), None, max_sigma=1.5)
    assert plain.decoder() is None
    chunk = plain.decode(cond[0].numpy(), action.reshape(-1).numpy(), {"agent_pos": HOME_ACTION})
    np.testing.assert_array_equal(chunk, plain.normalizer.unnormalize_action(eager[0].double().numpy()))


def test_a_steering_run_loads_as_a_steered_policy_whose_noise_is_the_sac_actors(steered_run, base_run):
    from pinchbot.steer.env import NoiseSteeringEnv, SteerGoal
    from pinchbot.steer.train import SAC_STATE, STATE_DIR, _make_sac
    from pinchbot.utils.checkpoint import load_state

    policy = load_policy(steered_run)
    assert isinstance(policy, SteeredPolicy) and policy.actor is not None
    # Rebuild SB3's SAC from the stored state: its deterministic action is what the policy uses.
    goal = SteerGoal(6.0, 0.06, demonstrate(0.06, 0.08, seed=1).clouds[-1])
    env = NoiseSteeringEnv(policy, [goal], rollout=ROLLOUT)
    model = _make_sac(env, _cfg())
    state, _ = load_state(Path(steered_run) / STATE_DIR / SAC_STATE)
    model.policy.load_state_dict(state["policy"])
    cond, _ = env.reset()
    sb3_action, _ = model.predict(cond, deterministic=True)
    np.testing.assert_allclose(policy.act(cond), sb3_action, atol=1e-6)
    # The same rollout loop runs it, and its chunks are not the base policy's.
    sim = PinchPotEnv(max_steps=8)
    opts = {"height_m": 0.06, "goal_cloud": goal.cloud}
    steered = rollout(sim, policy, RolloutConfig(max_actions=4), seed=7, options=opts)
    base = rollout(sim, load_policy(base_run), RolloutConfig(max_actions=4), seed=7, options=opts)
    n = min(steered.n_actions, base.n_actions)
    assert n >= 1 and steered.stop_reason in ("gamma", "cap")
    assert not np.allclose(steered.actions[:n], base.actions[:n])


def test_a_steering_run_writes_episode_return_final_cd_sac_losses_and_simulator_share_to_tensorboard(
    steered_run,
):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from pinchbot.steer.log import read_log

    events = EventAccumulator(str(Path(steered_run) / "tb"))
    events.Reload()
    tags = set(events.Tags()["scalars"])
    assert {"episode/return", "episode/final_cd_mm", "episode/pinches", "loop/simulator_share"} <= tags
    assert {"sac/actor_loss", "sac/critic_loss", "sac/ent_coef"} <= tags
    log = read_log(steered_run)
    for tag, key in (("episode/return", "return"), ("episode/final_cd_mm", "final_cd_mm")):
        got = events.Scalars(tag)
        assert [e.step for e in got] == [r["step"] for r in log] and len(log) >= 3
        np.testing.assert_allclose([e.value for e in got], [r[key] for r in log], rtol=1e-6)
    losses = events.Scalars("sac/critic_loss")  # episodes with gradient steps: after learning_starts
    assert losses and min(e.step for e in losses) > STEER_ARGS["learning_starts"]
    assert all(np.isfinite(e.value) for e in losses)
    shares = [e.value for e in events.Scalars("loop/simulator_share")]
    assert shares and all(0 < v < 1 for v in shares)


def test_a_killed_steering_run_continues_from_its_checkpoint_to_the_uninterrupted_result(
    steered_run, base_run, tmp_path
):
    out = tmp_path / "b"
    args = [f"{k}={v}".replace(" ", "") for k, v in STEER_ARGS.items()]
    cmd = [sys.executable, "-m", "pinchbot.cli", "steer", "--policy", str(base_run), "--out", str(out)]
    cmd += [*args, "rollout.max_actions=8", "--goals", "6"]
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    state = out / "state" / "sac.safetensors"
    deadline = time.monotonic() + 120
    while not state.exists() and proc.poll() is None and time.monotonic() < deadline:
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert state.exists(), proc.stderr.read().decode()[-2000:]
    assert not (out / "run.json").exists(), "the run finished before it could be killed"
    messages = []  # resumed with the env in this process (the run began with it in a worker)
    summary = steer(base_run, out, _cfg(env_worker=False), progress=messages.append)
    assert any("resuming" in m for m in messages)
    assert summary["steps"] == STEER_ARGS["steps"]
    assert 0 < summary["simulator_share"] < 1
    a, _ = load_weights(Path(steered_run) / "actor.safetensors")
    b, _ = load_weights(out / "actor.safetensors")
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    strip = lambda p: [line.rsplit(",", 1)[0] for line in (p / "log.csv").read_text().splitlines()]  # noqa: E731
    assert strip(Path(steered_run)) == strip(out)  # every episode but its wall time


def test_the_env_in_a_worker_process_and_in_this_one_give_the_same_steering_run(
    steered_run, base_run, tmp_path
):
    from pinchbot.steer.train import SAC_STATE, STATE_DIR
    from pinchbot.utils.checkpoint import load_state

    assert SteerConfig().env_worker and _cfg().env_worker  # steered_run's env ran in a worker process
    out = tmp_path / "here"
    steer(base_run, out, _cfg(env_worker=False), progress=lambda s: None)
    # One gradient step before every transition after learning_starts (taken while the worker steps).
    for run in (Path(steered_run), out):
        state, meta = load_state(run / STATE_DIR / SAC_STATE)
        assert state["n_updates"] == STEER_ARGS["steps"] - STEER_ARGS["learning_starts"] - 1
        assert meta["pinches"] > STEER_ARGS["steps"]
    a, _ = load_weights(Path(steered_run) / "actor.safetensors")
    b, _ = load_weights(out / "actor.safetensors")
    init = _make_untrained_actor(base_run)
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)
    assert not all(torch.equal(a[k], init[k]) for k in a)  # it trained
    strip = lambda p: [line.rsplit(",", 1)[0] for line in (p / "log.csv").read_text().splitlines()]  # noqa: E731
    assert strip(Path(steered_run)) == strip(out)


def test_a_worker_that_cannot_build_the_env_is_reported_in_one_line(tmp_path):
    from pinchbot.steer.vec import steer_vec_env

    with pytest.raises(RuntimeError, match="worker process died"):
        steer_vec_env(tmp_path / "missing", [], _cfg())


def _make_untrained_actor(base_run) -> dict:
    """The SAC actor's weights at step 0 of a run of ``_cfg()`` (SB3 initialises them from the seed)."""
    from pinchbot.policy.steered import steered_from_base
    from pinchbot.steer.env import NoiseSteeringEnv, SteerGoal
    from pinchbot.steer.train import _actor_state, _make_sac

    goal = SteerGoal(6.0, 0.06, demonstrate(0.06, 0.08, seed=1).clouds[-1])
    env = NoiseSteeringEnv(steered_from_base(load_policy(base_run), None, 1.5), [goal], rollout=ROLLOUT)
    return _actor_state(_make_sac(env, _cfg()))


def test_steering_into_a_folder_of_other_settings_is_refused(steered_run, base_run, tmp_path):
    with pytest.raises(ValueError, match="other settings"):
        steer(base_run, steered_run, _cfg(seed=1))
    with pytest.raises(FileNotFoundError, match="not a trained policy run"):
        steer(tmp_path, tmp_path / "x", _cfg())
    with pytest.raises(ValueError, match="itself a steering run"):
        steer(steered_run, tmp_path / "y", _cfg())


def test_steer_compare_pairs_base_and_steered_on_held_out_extrapolated_goals(steered_run, base_run, tmp_path):
    from pinchbot.pipeline.steering import compare_steering

    policies = {"base": str(base_run), "steered": str(steered_run), "again": str(steered_run)}
    summary = compare_steering(
        policies,
        tmp_path,
        goals_cm=(6.0,),
        runs=1,
        heights_m=(0.075,),
        rollout=RolloutConfig(max_actions=2),
        progress=str,
    )
    rows = {r["policy"]: r for r in summary["rows"]}
    assert rows["base"]["n_actions"]["n"] == rows["steered"]["n_actions"]["n"] == 1
    assert rows["base"]["goal_diameter_mm"] == rows["steered"]["goal_diameter_mm"]  # the same goal
    assert rows["base"]["goal_diameter_mm"]["mean"] < 68.0  # outside the 7-12 cm demonstrations
    assert [t["compared"] for t in summary["tests"]] == ["steered - base", "again - base"]  # each steered
    assert summary["tests"][0]["n_pairs"] == 1
    assert summary["tests"][0]["mean_diff_cd_mm"] == summary["tests"][1]["mean_diff_cd_mm"]
    assert "| 6 | steered |" in (tmp_path / "steering.md").read_text()


def test_an_episodes_return_is_the_decrease_of_chamfer_distance_plus_the_stop_bonus(base_run):
    from pinchbot.metrics import chamfer_mm
    from pinchbot.policy.steered import steered_from_base
    from pinchbot.steer.env import NoiseSteeringEnv, RewardConfig, SteerGoal

    policy = steered_from_base(load_policy(base_run), None, 1.5)
    goal = SteerGoal(8.0, 0.06, demonstrate(0.06, 0.08, seed=1).clouds[-1])
    env = NoiseSteeringEnv(policy, [goal], rollout=ROLLOUT, reward=RewardConfig(tear_penalty_mm=0.0))
    env.reset()
    cd0 = chamfer_mm(env._cloud, env._goal)
    total, done, info = 0.0, False, {}
    while not done:
        _, r, term, trunc, info = env.step(np.zeros(policy.action_dim, np.float32))
        total, done = total + r, term or trunc
    bonus = max(0.0, 10.0 - info["final_cd_mm"]) if info["stopped"] else 0.0
    assert info["n_actions"] <= ROLLOUT.max_actions and env.pinches == info["n_actions"]
    assert total == pytest.approx(cd0 - info["final_cd_mm"] + bonus)
    assert info["episode_return"] == pytest.approx(total)


def test_the_steering_env_stops_episodes_by_the_policys_plateau_termination_as_the_rollout_does(base_run):
    import dataclasses

    from pinchbot.policy.steered import steered_from_base
    from pinchbot.steer.env import NoiseSteeringEnv, SteerGoal

    goal = SteerGoal(8.0, 0.06, demonstrate(0.06, 0.08, seed=1).clouds[-1])
    sim = PinchPotEnv(max_steps=8)
    opts = {"height_m": 0.06, "goal_cloud": goal.cloud}
    # gain 1e6 mm: the rule holds as soon as it can (after `window` actions); gain 0: it never holds, so
    # the (untrained) chunks' own gammas, several above the threshold, must not stop the episode either.
    for window, gain, n_actions in [(1, 1e6, 2), (3, 1e6, 4), (1, 0.0, ROLLOUT.max_actions)]:
        policy = steered_from_base(load_policy(base_run), None, 1.5)
        policy.cfg = dataclasses.replace(
            policy.cfg, termination="plateau", plateau_window=window, plateau_gain_mm=gain
        )
        env = NoiseSteeringEnv(policy, [goal], rollout=ROLLOUT)
        env.reset()
        done, info = False, {}
        while not done:
            _, _, stopped, truncated, info = env.step(np.zeros(policy.action_dim, np.float32))
            done = stopped or truncated
        assert info["n_actions"] == n_actions and info["stopped"] == (gain > 0)
        result = rollout(sim, policy, ROLLOUT, seed=7, options=opts)
        assert result.n_actions == n_actions and result.stop_reason == ("gamma" if gain > 0 else "cap")
