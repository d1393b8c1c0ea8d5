"""Simulator pinches/s inside the steering RL loop vs the simulator's own rate, in one process.

The RL loop is ``pinchbot steer``'s: Stable-Baselines3 SAC (the default ``SteerConfig``: batch 256,
256x256 MLPs, one gradient step per transition) on ``NoiseSteeringEnv`` (one transition = one DDIM
replanning of the frozen policy + up to 4 pinches in PinchPot-v0, each with a 2048-point observation
and its CD). The reference is ``benchmarks/bench_sim.py``'s ``measure``: random pinches through
``gym.make("PinchPot-v0")`` and the demonstrator's pinches with observations, timed in this process.
It also splits one transition's time into its parts (DDIM decode, condition, pinches, SAC update),
times the decode with the compiled U-Net ``SteeredPolicy.decode`` uses against the eager one, and
gives the share of the loop's CPU time spent in PinchPot-v0's steps: the loop's pinch rate over the
simulator's rate on the same pinches, which a shared machine's load does not move (the ratios to
bench_sim's rates compare runs a minute apart, whose load may differ).

Run: .venv/bin/python benchmarks/bench_steer.py --policy RUN [--transitions 60]
(single-threaded torch, like ``pinchbot steer``; the load average is printed with the figures).
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--policy", required=True, help="trained policy run directory")
    parser.add_argument("--transitions", type=int, default=60, help="SAC transitions to time")
    args = parser.parse_args()
    torch.set_num_threads(1)

    from bench_sim import N_PINCHES, measure
    from stable_baselines3.common.callbacks import BaseCallback

    from pinchbot.policy.loading import load_policy
    from pinchbot.policy.steered import steered_from_base
    from pinchbot.steer.env import NoiseSteeringEnv
    from pinchbot.steer.train import SteerConfig, _make_sac, training_goals

    load0 = os.getloadavg()[0]
    sim = measure(repeats=2)
    sim_rate = {k: N_PINCHES / np.median([w for w, _ in sim[k]]) for k in ("random_env", "demo_obs")}
    sim_cpu_rate = N_PINCHES / np.median([c for _, c in sim["random_env"]])

    cfg = SteerConfig(goals_cm=(6.0,), heights_m=(0.065,), goal_variants=1, learning_starts=0)
    cfg.steps = args.transitions + 300  # the buffer size; batch 256 needs transitions in the buffer
    base = load_policy(args.policy, seed=0)
    steered = steered_from_base(base, None, cfg.max_sigma)
    with tempfile.TemporaryDirectory() as tmp:
        env = NoiseSteeringEnv(steered, training_goals(cfg, Path(tmp)), cfg.seed, cfg.rollout, cfg.reward)
    model = _make_sac(env, cfg)
    # Fill the buffer with 256 random transitions without simulating (the update's cost only
    # depends on the batch), so every timed transition below trains on a full batch.
    buf = model.replay_buffer
    rng = np.random.default_rng(0)
    for _ in range(cfg.batch_size):
        obs = rng.normal(size=(1, steered.obs_dim)).astype(np.float32)
        act = rng.uniform(-1, 1, (1, steered.action_dim)).astype(np.float32)
        buf.add(obs, obs, act, np.zeros(1), np.zeros(1), [{}])

    class Count(BaseCallback):
        def _on_step(self):
            return True

    # CPU time spent in the loop's parts (the simulator's steps, the DDIM decode, the SAC updates),
    # under the same load as the loop's own.
    cpu = {"sim": 0.0, "decode": 0.0, "sac": 0.0}

    def timed(fn, key):
        def wrapper(*a, **kw):
            t = time.process_time()
            out = fn(*a, **kw)
            cpu[key] += time.process_time() - t
            return out

        return wrapper

    sim_step, decode, train = env.sim.step, steered.decode, model.train
    env.sim.step, steered.decode, model.train = (
        timed(sim_step, "sim"),
        timed(decode, "decode"),
        timed(train, "sac"),
    )
    p0 = env.pinches
    w, c = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=args.transitions, callback=Count())
    loop_wall, loop_cpu = time.perf_counter() - w, time.process_time() - c
    env.sim.step, steered.decode, model.train = sim_step, decode, train
    pinches = env.pinches - p0

    # One transition's parts, timed on their own.
    cond, _ = env.reset()
    a = np.zeros(steered.action_dim, np.float32)
    t_decode = _median(lambda: steered.decode(cond, a, env._obs), 10)
    c, noise = torch.as_tensor(cond[None]), torch.zeros(1, steered.horizon, 8)
    t_eager = _median(lambda: base.model.sample(c, steered.scheduler, None, noise=noise), 10)
    t_observe = _median(lambda: steered.observe(env._obs), 10)
    t_update = _median(lambda: model.train(gradient_steps=1, batch_size=cfg.batch_size), 10)
    load1 = os.getloadavg()[0]

    rl_rate = pinches / loop_wall
    print(f"load average (1 min): {load0:.1f} before, {load1:.1f} after, on {os.cpu_count()} cores")
    print(
        f"bench_sim random pinches, PinchPot-v0 : {sim_rate['random_env']:6.1f} pinches/s"
        f" ({sim_cpu_rate:.1f} per CPU-s)"
    )
    print(f"bench_sim demonstrator pinches + obs  : {sim_rate['demo_obs']:6.1f} pinches/s")
    print(
        f"steering RL loop (SAC, {args.transitions} transitions, {pinches} pinches): "
        f"{rl_rate:6.1f} pinches/s wall ({pinches / loop_cpu:.1f} per CPU-s) = "
        f"{rl_rate / sim_rate['random_env']:.2f}x PinchPot-v0's "
        f"({pinches / loop_cpu / sim_cpu_rate:.2f}x per CPU-s), "
        f"{rl_rate / sim_rate['demo_obs']:.2f}x the demonstrator mix's"
    )
    print(
        f"the loop's {loop_cpu:.1f} CPU-s: PinchPot-v0 steps {cpu['sim']:.1f} "
        f"({cpu['sim'] / loop_cpu:.2f}: the loop's rate / the same pinches' simulator-only rate), "
        f"DDIM decode {cpu['decode']:.1f}, SAC updates "
        f"{cpu['sac']:.1f}, the rest {loop_cpu - sum(cpu.values()):.1f}"
    )
    print(
        f"DDIM decode (batch 1): compiled U-Net {1000 * t_decode:.0f} ms, eager {1000 * t_eager:.0f} ms "
        f"({t_eager / t_decode:.2f}x)"
    )
    per = loop_wall / args.transitions
    rest = per - t_decode - t_observe - t_update
    print(
        f"one transition {1000 * per:.0f} ms: DDIM decode {1000 * t_decode:.0f} ms, condition "
        f"{1000 * t_observe:.0f} ms, SAC update (batch {cfg.batch_size}) {1000 * t_update:.0f} ms, "
        f"{pinches / args.transitions:.1f} pinches + rest {1000 * rest:.0f} ms"
    )


def _median(fn, n: int) -> float:
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


if __name__ == "__main__":
    main()
