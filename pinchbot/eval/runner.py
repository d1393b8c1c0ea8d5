"""Closed-loop evaluation of a policy on held-out goals: episodes over workers, atomic files, resume.

``evaluate(policy, out_dir, EvalConfig(goals_cm=(8, 10, 12), runs=3))`` runs one episode per
(goal, run) (goals: :mod:`pinchbot.eval.goals`) through :func:`pinchbot.control.rollout.rollout` and
writes, per episode, ``episodes/<goal>_run<r>.json`` (metrics, raw and executed actions, per-step
CD / diameter, n actions, seeds) and ``episodes/<goal>_run<r>.npz`` (observed clouds and the goal).
The JSON is written last and atomically, so it marks a finished episode: a killed evaluation, run
again with the same arguments, skips every episode whose JSON exists and redoes only the rest.
``eval.json`` records what was evaluated; reusing a folder for a different policy or different loop
settings is refused, while more goals or runs may be added to it later.
``summary.md`` / ``summary.csv`` (mean and std per goal) are rebuilt from the episode files.

``policy`` is a training run directory (loaded with ``pinchbot.load_policy``), the string
``"demonstrator"`` (the scripted demonstrator's own run towards each goal, with another seed, scored
like a rollout: the reference the policies are compared with), or a
picklable zero-argument factory returning a policy object.
"""

from __future__ import annotations

import io
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from pinchbot.config import check
from pinchbot.control.rollout import RolloutConfig, rollout, score_episode
from pinchbot.control.subgoals import SubgoalSchedule
from pinchbot.eval.goals import (
    DEMONSTRATOR_OFFSET,
    EVAL_SEED_BASE,
    GoalSpec,
    demonstration,
    goal_episode,
    goal_specs,
)
from pinchbot.utils.io import atomic_write_bytes, atomic_write_json

DEMONSTRATOR = "demonstrator"


@dataclass
class EvalConfig:
    """What to evaluate and how.

    goals_cm: goal bowl diameters [cm] (paper 8, 10, 12).
    runs: episodes per goal, each with its own held-out goal seed (paper 3).
    heights_m: initial cylinder heights [m]; run r uses heights_m[r % len].
    workers: parallel worker processes (1 = in this process).
    seed_base: first held-out seed (see :mod:`pinchbot.eval.goals`).
    device: torch device for the policy.
    save_clouds: write every observed cloud of an episode to its ``.npz`` (filmstrips, shapes).
    rollout: loop, termination and projection settings.
    """

    goals_cm: tuple = (8.0, 10.0, 12.0)
    runs: int = 3
    heights_m: tuple = (0.055, 0.065, 0.075)
    workers: int = 1
    seed_base: int = EVAL_SEED_BASE
    device: str = "cpu"
    save_clouds: bool = True
    rollout: RolloutConfig = field(default_factory=RolloutConfig)

    def __post_init__(self):
        self.goals_cm = tuple(float(g) for g in self.goals_cm)
        self.heights_m = tuple(float(h) for h in self.heights_m)
        check(len(self.goals_cm) > 0, "eval.goals_cm must name at least one goal diameter")
        check(
            all(7.0 <= g <= 12.0 for g in self.goals_cm),
            f"eval.goals_cm must be diameters in cm within 7-12 (demonstrator range), got {self.goals_cm}",
        )
        check(
            isinstance(self.runs, int) and 1 <= self.runs < 100,
            f"eval.runs must be in [1, 99], got {self.runs!r}",
        )
        check(
            len(self.heights_m) > 0 and all(0.05 <= h <= 0.08 for h in self.heights_m),
            f"eval.heights_m must be cylinder heights in metres within 0.05-0.08, got {self.heights_m}",
        )
        check(
            isinstance(self.workers, int) and self.workers >= 1,
            f"eval.workers must be >= 1, got {self.workers!r}",
        )
        if isinstance(self.rollout, dict):
            self.rollout = RolloutConfig(**self.rollout)

    def fingerprint(self, policy) -> dict:
        """What makes episodes of two evaluations comparable.

        Workers and device do not change the numbers; goals and runs only choose WHICH episodes
        (each one's seeds follow from its goal and run), so a folder may grow by more goals or runs.
        """
        d = asdict(self)
        for k in ("workers", "device", "save_clouds", "goals_cm", "runs"):
            d.pop(k)
        d["rollout"].pop("keep_clouds")
        return {"policy": _policy_name(policy), "config": d}


def _policy_name(policy) -> str:
    if callable(policy):
        return (
            f"{getattr(policy, '__module__', '?')}.{getattr(policy, '__qualname__', type(policy).__name__)}"
        )
    if str(policy) == DEMONSTRATOR:
        return DEMONSTRATOR
    return str(Path(policy).resolve())


def make_env(max_actions: int, gamma_threshold: float = 0.95):
    """The simulator env, with its step cap and gamma threshold those of the loop (the loop decides)."""
    import gymnasium as gym

    import pinchbot  # noqa: F401  (registers PinchPot-v0)

    env = gym.make("PinchPot-v0", max_steps=max(int(max_actions), 1), gamma_threshold=gamma_threshold)
    return env.unwrapped


def policy_subgoal_spec(policy) -> tuple[int, int] | None:
    """(step, count) if ``policy.conditioning == "subgoal"``, else None."""
    if getattr(policy, "conditioning", None) != "subgoal":
        return None
    return int(policy.subgoal_step), int(policy.n_subgoals)


def _load_policy(policy, device: str):
    if policy == DEMONSTRATOR:
        return DEMONSTRATOR
    if callable(policy):
        return policy()
    import pinchbot

    return pinchbot.load_policy(policy, device=device, seed=0)


# Torch threads per evaluating process (see ``evaluate``): episodes are simulator-bound, so one
# thread costs little, and every process computes bit-identical actions.
EVAL_TORCH_THREADS = 1
# Worker state (one env and one policy per process).
_WORKER: dict = {}


def _init_worker(policy, cfg: EvalConfig, cache_dir: str, threads: int | None = None) -> None:
    if threads is not None:
        import torch

        torch.set_num_threads(max(1, threads))
    _WORKER.update(
        policy=policy,
        env=None
        if policy == DEMONSTRATOR
        else make_env(cfg.rollout.max_actions, cfg.rollout.gamma_threshold),
        cfg=cfg,
        cache_dir=cache_dir,
        policy_name=_policy_name(policy),
    )


def _worker_episode(spec: GoalSpec, out_dir: str) -> dict:
    w = _WORKER
    # A fresh policy per episode (~0.5 s): no state of an earlier episode (action queue, cached
    # point subsets, noise streams) can leak in, so a result does not depend on which worker ran
    # which episodes before it.
    policy = _load_policy(w["policy"], w["cfg"].device)
    return run_episode(w["env"], policy, spec, w["cfg"], out_dir, w["cache_dir"], w["policy_name"])


def episode_paths(out_dir: str | Path, spec: GoalSpec) -> tuple[Path, Path]:
    ep_dir = Path(out_dir) / "episodes"
    return ep_dir / f"{spec.name}.json", ep_dir / f"{spec.name}.npz"


def run_episode(
    env, policy, spec: GoalSpec, cfg: EvalConfig, out_dir, cache_dir, policy_name: str = ""
) -> dict:
    """One evaluation episode; writes its ``.npz`` then its ``.json`` (atomically) and returns the record."""
    t0 = time.perf_counter()
    goal_ep = goal_episode(spec, cache_dir)
    goal = goal_ep.clouds[-1]
    env_seed, sub = spec.seed, None
    if policy == DEMONSTRATOR:
        # The demonstrator's own closed-loop run towards the goal, from the same cylinder, another seed.
        env_seed = spec.seed + DEMONSTRATOR_OFFSET
        demo = demonstration(spec.height_m, spec.diameter_cm, env_seed, cache_dir)
        result = score_episode(demo.clouds, demo.actions, goal, cfg.rollout.emd_every_step)
    else:
        sub = policy_subgoal_spec(policy)
        schedule = SubgoalSchedule(goal_ep.clouds, *sub) if sub else None
        result = rollout(
            env,
            policy,
            cfg.rollout,
            seed=env_seed,
            options={"height_m": spec.height_m, "goal_cloud": goal},
            subgoals=schedule,
            policy_seed=spec.seed,
        )
    json_path, npz_path = episode_paths(out_dir, spec)
    if cfg.save_clouds and result.clouds is not None:
        buf = io.BytesIO()
        np.savez_compressed(buf, clouds=result.clouds, goal=goal)
        atomic_write_bytes(npz_path, buf.getvalue())
    record = {
        "complete": True,
        "policy": policy_name,
        "goal_cm": spec.diameter_cm,
        "run": spec.run,
        "height_m": spec.height_m,
        "goal_seed": spec.seed,
        "env_seed": env_seed,
        "policy_seed": spec.seed,
        "goal_demo_actions": len(goal_ep.actions),
        "subgoals": list(sub) if sub else None,
        "projection": asdict(cfg.rollout.projection),
        **result.to_dict(),
        "wall_time_s": time.perf_counter() - t0,
        "clouds_file": npz_path.name if cfg.save_clouds else None,
    }
    atomic_write_json(json_path, record)
    return record


def load_episode_record(path: str | Path) -> dict | None:
    """A finished episode's record, or None if the file is missing, partial or unreadable."""
    try:
        rec = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return None
    return rec if isinstance(rec, dict) and rec.get("complete") else None


def _claim_out_dir(out_dir: Path, fingerprint: dict) -> None:
    meta = out_dir / "eval.json"
    if meta.exists():
        old = json.loads(meta.read_text())
        if old != fingerprint:
            raise ValueError(
                f"{out_dir} holds an evaluation of {old.get('policy')} with other settings; "
                "use another --out (or delete the folder) to evaluate something else"
            )
    else:
        atomic_write_json(meta, fingerprint)


def evaluate(
    policy,
    out_dir: str | Path,
    cfg: EvalConfig | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = True,
) -> list[dict]:
    """Evaluate ``policy`` (run dir, ``"demonstrator"`` or factory) on every (goal, run); resumable.

    Returns the episode records in goal/run order (finished ones read from disk, new ones run).
    ``cache_dir`` holds the goal demonstrations (default ``out_dir/goals``; share it between evaluations).
    """
    cfg = cfg or EvalConfig()
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    cache_dir = str(cache_dir or out_dir / "goals")
    fp = json.loads(json.dumps(cfg.fingerprint(policy)))
    _claim_out_dir(out_dir, fp)
    specs = goal_specs(cfg.goals_cm, cfg.runs, cfg.heights_m, cfg.seed_base)
    records: dict[str, dict] = {}
    for s in specs:
        rec = load_episode_record(episode_paths(out_dir, s)[0])
        if rec is not None:
            records[s.name] = rec
    todo = [s for s in specs if s.name not in records]
    bar = _progress(len(specs), len(records), progress, f"eval {out_dir.name}")
    try:
        if todo and cfg.workers == 1:
            import torch

            # The policy runs single-threaded here as in the workers: torch's results depend on the
            # thread count in the last bits, and the clay amplifies that, so 1 and K workers agree.
            threads = torch.get_num_threads()
            _init_worker(policy, cfg, cache_dir, EVAL_TORCH_THREADS)
            try:
                for s in todo:
                    records[s.name] = _worker_episode(s, str(out_dir))
                    _tick(bar, records[s.name])
            finally:
                torch.set_num_threads(threads)
        elif todo:
            _run_pool(policy, cfg, cache_dir, todo, out_dir, records, bar)
    finally:
        if bar is not None:
            bar.close()
    from pinchbot.eval.tables import write_eval_summary

    write_eval_summary(out_dir)
    return [records[s.name] for s in specs]


def _run_pool(policy, cfg, cache_dir, todo, out_dir, records, bar) -> None:
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed

    workers = min(cfg.workers, len(todo))
    with ProcessPoolExecutor(
        workers,
        mp_context=mp.get_context("spawn"),
        initializer=_init_worker,
        initargs=(policy, cfg, cache_dir, EVAL_TORCH_THREADS),
    ) as pool:
        futures = {pool.submit(_worker_episode, s, str(out_dir)): s for s in todo}
        try:
            for fut in as_completed(futures):
                rec = fut.result()
                records[futures[fut].name] = rec
                _tick(bar, rec)
        except BaseException:
            pool.shutdown(wait=False, cancel_futures=True)
            raise


def _progress(total: int, done: int, enabled: bool, desc: str):
    if not enabled:
        return None
    from tqdm import tqdm

    return tqdm(total=total, initial=done, desc=desc, unit="episode")


def _tick(bar, rec: dict) -> None:
    if bar is not None:
        bar.set_postfix(cd_mm=f"{rec['final']['cd_mm']:.1f}", n=rec["n_actions"])
        bar.update(1)
