"""Simulator pinches/s inside the steering RL loop vs the simulator's own rate.

The RL loop is ``pinchbot steer``'s: Stable-Baselines3 SAC (the default ``SteerConfig``: batch 256,
256x256 MLPs, one gradient step per transition) on ``NoiseSteeringEnv`` (one transition = one DDIM
replanning of the frozen policy + up to 4 pinches in PinchPot-v0, each with a 2048-point observation
and its CD), timed both ways ``pinchbot.steer.vec`` runs it: the env in a worker process while this
one takes SAC's gradient step (``env_worker``, the default), and everything in this process one after
the other (the same numbers). The reference is ``benchmarks/bench_sim.py``'s ``measure``: random
pinches through ``gym.make("PinchPot-v0")`` and the demonstrator's pinches with observations, timed in
this process. For the loop in one process it splits the CPU time into its parts (PinchPot-v0's steps,
DDIM decode, SAC updates; a machine's load does not move these shares, unlike ratios between runs a
minute apart), and times one transition's parts on their own. For the worker loop it gives the CPU
time of both processes. For both, the share of the loop's wall time spent in PinchPot-v0's steps: the
loop's pinch rate over the simulator's own on the same pinches, measured at the same moment.

Run: .venv/bin/python benchmarks/bench_steer.py --policy RUN [--transitions 60]
(single-threaded torch in each process, like ``pinchbot steer``; the load average is printed with the
figures).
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

    from pinchbot.steer.train import SteerConfig, training_goals

    load0 = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        goals = training_goals(SteerConfig(goals_cm=(6.0,), heights_m=(0.065,), goal_variants=1), Path(tmp))
    # bench_sim before and after the loops (a shared machine's speed drifts within a minute)
    sim = measure(repeats=1)
    there = _loop(args.policy, goals, args.transitions, worker=True)
    here = _loop(args.policy, goals, args.transitions, worker=False)
    sim2 = measure(repeats=1)
    sim = {k: sim[k] + sim2[k] for k in ("random_env", "demo_obs")}
    sim_rate = {k: N_PINCHES / np.median([w for w, _ in sim[k]]) for k in ("random_env", "demo_obs")}
    sim_cpu_rate = N_PINCHES / np.median([c for _, c in sim["random_env"]])
    spread = [N_PINCHES / w for w, _ in sim["random_env"]]
    load1 = os.getloadavg()[0]

    print(f"load average (1 min): {load0:.1f} before, {load1:.1f} after, on {os.cpu_count()} cores")
    print(
        f"bench_sim random pinches, PinchPot-v0 : {sim_rate['random_env']:6.1f} pinches/s"
        f" ({sim_cpu_rate:.1f} per CPU-s; {spread[0]:.1f} before the loops, {spread[1]:.1f} after)"
    )
    print(f"bench_sim demonstrator pinches + obs  : {sim_rate['demo_obs']:6.1f} pinches/s")
    for name, r in (("env in a worker process (default)", there), ("all in one process", here)):
        rate, cpu_rate = r["pinches"] / r["wall"], r["pinches"] / r["cpu"]
        print(
            f"steering RL loop, {name} ({args.transitions} transitions, {r['pinches']} pinches): "
            f"{rate:6.1f} pinches/s = {rate / sim_rate['random_env']:.2f}x PinchPot-v0's random mix, "
            f"{rate / sim_rate['demo_obs']:.2f}x the demonstrator mix's; {r['cpu']:.1f} CPU-s "
            f"({cpu_rate:.1f} pinches per CPU-s = {cpu_rate / sim_cpu_rate:.2f}x)" + r["cpu_note"]
        )
        print(
            f"  time in PinchPot-v0's steps / the loop's wall time: {r['share']:.2f} (the loop's rate over "
            "the simulator's own on the same pinches, measured at the same moment)"
        )
    cpu = here["parts"]
    print(
        f"the one-process loop's {here['cpu']:.1f} CPU-s: PinchPot-v0 steps {cpu['sim']:.1f} "
        f"({cpu['sim'] / here['cpu']:.2f}: its rate / the same pinches' simulator-only rate), "
        f"DDIM decode {cpu['decode']:.1f}, SAC updates {cpu['sac']:.1f}, "
        f"the rest {here['cpu'] - sum(cpu.values()):.1f}"
    )
    t = here["alone"]
    print(
        f"DDIM decode (batch 1): ONNX Runtime U-Net {1000 * t['decode']:.0f} ms, "
        f"eager {1000 * t['eager']:.0f} ms ({t['eager'] / t['decode']:.2f}x)"
    )
    per = here["wall"] / args.transitions
    rest = per - t["decode"] - t["observe"] - t["update"]
    print(
        f"one transition in one process {1000 * per:.0f} ms: DDIM decode {1000 * t['decode']:.0f} ms, "
        f"condition {1000 * t['observe']:.0f} ms, SAC update (batch 256) {1000 * t['update']:.0f} ms, "
        f"{here['pinches'] / args.transitions:.1f} pinches + rest {1000 * rest:.0f} ms; with the env in a "
        f"worker {1000 * there['wall'] / args.transitions:.0f} ms"
    )


def _loop(policy_run: str, goals, transitions: int, worker: bool) -> dict:
    """Time ``transitions`` SAC transitions of the steering loop, on a replay buffer already holding a
    full batch (so every timed transition takes a batch-256 gradient step)."""
    from stable_baselines3.common.callbacks import BaseCallback

    from pinchbot.steer.train import SteerConfig, _make_sac
    from pinchbot.steer.vec import steer_vec_env

    cfg = SteerConfig(goals_cm=(6.0,), heights_m=(0.065,), goal_variants=1, learning_starts=0)
    cfg.steps = transitions + 300  # the buffer size
    cfg.env_worker = worker
    venv = steer_vec_env(policy_run, goals, cfg)
    model = _make_sac(venv, cfg)
    # 256 random transitions without simulating (the update's cost only depends on the batch).
    rng = np.random.default_rng(0)
    obs_dim, act_dim = model.observation_space.shape[0], model.action_space.shape[0]
    for _ in range(cfg.batch_size):
        obs = rng.normal(size=(1, obs_dim)).astype(np.float32)
        act = rng.uniform(-1, 1, (1, act_dim)).astype(np.float32)
        model.replay_buffer.add(obs, obs, act, np.zeros(1), np.zeros(1), [{}])

    class Count(BaseCallback):
        def _on_step(self):
            return True

    out: dict = {"cpu_note": ""}
    cpu = {"sim": 0.0, "decode": 0.0, "sac": 0.0}
    if not worker:  # the CPU time of the loop's parts, under the same load as the loop's own
        env = venv.venv.envs[0]

        def timed(obj, name, key):
            fn = getattr(obj, name)

            def wrapper(*a, **kw):
                t = time.process_time()
                result = fn(*a, **kw)
                cpu[key] += time.process_time() - t
                return result

            setattr(obj, name, wrapper)

        timed(env.sim, "step", "sim")
        timed(env.policy, "decode", "decode")
        timed(model, "train", "sac")
    c0 = venv.env_method("counters")[0]
    worker_cpu0 = _worker_cpu(venv) if worker else 0.0
    w, c = time.perf_counter(), time.process_time()
    model.learn(total_timesteps=transitions, callback=Count())
    out["wall"], out["cpu"] = time.perf_counter() - w, time.process_time() - c
    c1 = venv.env_method("counters")[0]
    out["pinches"] = c1["pinches"] - c0["pinches"]
    out["share"] = (c1["sim_s"] - c0["sim_s"]) / out["wall"]
    if worker:
        main_cpu, worker_cpu = out["cpu"], _worker_cpu(venv) - worker_cpu0
        out["cpu"] = main_cpu + worker_cpu
        out["cpu_note"] = f": {worker_cpu:.1f} in the worker, {main_cpu:.1f} here"
    else:
        out["parts"] = cpu
        for obj, name in ((env.sim, "step"), (env.policy, "decode"), (model, "train")):
            delattr(obj, name)  # the class's own method again
        out["alone"] = _parts(env, model, cfg)
    venv.close()
    return out


def _parts(env, model, cfg) -> dict:
    """One transition's parts timed on their own [s]."""
    steered = env.policy
    cond, _ = env.reset()
    a = np.zeros(steered.action_dim, np.float32)
    c, noise = torch.as_tensor(cond[None]), torch.zeros(1, steered.horizon, 8)
    return {
        "decode": _median(lambda: steered.decode(cond, a, env._obs), 10),
        "eager": _median(lambda: steered.model.sample(c, steered.scheduler, None, noise=noise), 10),
        "observe": _median(lambda: steered.observe(env._obs), 10),
        "update": _median(lambda: model.train(gradient_steps=1, batch_size=cfg.batch_size), 10),
    }


def _worker_cpu(venv) -> float:
    """CPU seconds (user + system) of the SubprocVecEnv's worker process so far (Linux /proc)."""
    pid = venv.venv.processes[0].pid
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def _median(fn, n: int) -> float:
    times = []
    for _ in range(n):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


if __name__ == "__main__":
    main()
