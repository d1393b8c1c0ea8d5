"""Closed-loop evaluation of a policy on held-out goals: episodes over workers, atomic files, resume.

``evaluate(policy, out_dir, EvalConfig(goals_cm=(8, 10, 12), runs=3))`` runs one episode per
(goal, run) (goals: :mod:`pinchbot.eval.goals`) through :func:`pinchbot.control.rollout.rollout` and
writes, per episode, ``episodes/<goal>_run<r>.json`` (metrics, raw and executed actions, per-step
CD / diameter, n actions, seeds) and ``episodes/<goal>_run<r>.npz`` (observed clouds and the goal).
The JSON is written last and atomically, so it marks a finished episode: a killed evaluation, run
again with the same arguments, skips every episode whose JSON exists and redoes only the rest.
``eval.json`` records what was evaluated, keyed on what determines the result (a hash of the
policy's weights, config and normaliser, and the loop settings), not on paths: reusing a folder for a
retrained policy or other settings is refused, while more goals or runs may be added to it later.
``summary.md`` / ``summary.csv`` (mean and std per goal) are rebuilt from the episode files. The
folder layout is :mod:`pinchbot.eval.eval_dir`'s.

``policy`` is anything :func:`pinchbot.eval.sources.episode_source` takes: a training run directory,
the string ``"demonstrator"`` (the scripted demonstrator's own run towards each goal, with another
seed, scored like a rollout: the reference the policies are compared with), or a picklable
zero-argument factory returning a policy object.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from tqdm import tqdm

from pinchbot.config import check, from_dict
from pinchbot.control.rollout import RolloutConfig
from pinchbot.eval import eval_dir as ed
from pinchbot.eval.goals import EVAL_SEED_BASE, GoalSpec, goal_episode, goal_specs
from pinchbot.eval.sources import DEMONSTRATOR, episode_source
from pinchbot.eval.tables import write_eval_summary
from pinchbot.frames import BOWL_DIAMETER_RANGE_M, CYLINDER_HEIGHT_RANGE_M, EVAL_HEIGHTS_M
from pinchbot.metrics import compare_clouds
from pinchbot.perception.pipeline import perception_warnings_as_lines
from pinchbot.perception.rig import default_rig, load_rig, rig_sha256
from pinchbot.sim.env import OBSERVATIONS, PinchPotEnv
from pinchbot.utils.device import resolve_device
from pinchbot.utils.executor import Executor, LocalExecutor
from pinchbot.utils.lock import hold

__all__ = ["DEMONSTRATOR", "EvalConfig", "evaluate", "make_env", "run_episode"]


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
    observation: what the policy sees: "oracle" (samples of the true clay surface) or "cameras" (the
        five simulated RGB-D cameras fused by ``pinchbot.perception``); the recorded metrics are those
        of the observed cloud. rig: a camera-rig file for "cameras" (default: packaged).
    rollout: loop, termination and projection settings.
    """

    goals_cm: tuple = (8.0, 10.0, 12.0)
    runs: int = 3
    heights_m: tuple = EVAL_HEIGHTS_M
    workers: int = 1
    seed_base: int = EVAL_SEED_BASE
    device: str = "cpu"
    save_clouds: bool = True
    observation: str = "oracle"
    rig: str | None = None
    rollout: RolloutConfig = field(default_factory=RolloutConfig)

    def __post_init__(self):
        self.goals_cm = tuple(float(g) for g in self.goals_cm)
        self.heights_m = tuple(float(h) for h in self.heights_m)
        check(len(self.goals_cm) > 0, "eval.goals_cm must name at least one goal diameter")
        lo, hi = (round(100 * d, 6) for d in BOWL_DIAMETER_RANGE_M)  # 100 * 0.07 is 7.000000000000001
        check(
            all(lo <= g <= hi for g in self.goals_cm),
            f"eval.goals_cm must be diameters in cm within {lo:g}-{hi:g} (the demonstrator's range), "
            f"got {self.goals_cm}",
        )
        check(
            isinstance(self.runs, int) and 1 <= self.runs < 100,
            f"eval.runs must be in [1, 99], got {self.runs!r}",
        )
        lo, hi = CYLINDER_HEIGHT_RANGE_M
        check(
            len(self.heights_m) > 0 and all(lo - 1e-9 <= h <= hi + 1e-9 for h in self.heights_m),
            f"eval.heights_m must be cylinder heights in metres within {lo:g}-{hi:g}, got {self.heights_m}",
        )
        check(
            isinstance(self.workers, int) and self.workers >= 1,
            f"eval.workers must be >= 1, got {self.workers!r}",
        )
        check(
            self.observation in OBSERVATIONS,
            f"eval.observation must be one of {OBSERVATIONS}, got {self.observation!r}",
        )
        if isinstance(self.rollout, dict):
            self.rollout = from_dict(RolloutConfig, self.rollout, "rollout.")

    def fingerprint(self, source) -> dict:
        """What makes episodes of two evaluations comparable: the source's identity (a policy's weights,
        not its path) and the settings that change the numbers.

        Workers and device do not change the numbers; goals and runs only choose WHICH episodes
        (each one's seeds follow from its goal and run), so a folder may grow by more goals or runs.
        """
        d = asdict(self)
        for k in ("workers", "device", "save_clouds", "goals_cm", "runs"):
            d.pop(k)
        d["rollout"].pop("keep_clouds")
        if self.observation == "cameras":  # the rig by its content: an edited rig file is another rig
            d["rig"] = {"sha256": rig_sha256(load_rig(self.rig) if self.rig else default_rig())}
        return {"format": ed.EVAL_FORMAT, "source": source.identity(), "config": d}


def make_env(
    max_actions: int, gamma_threshold: float = 0.95, observation: str = "oracle", rig: str | None = None
) -> PinchPotEnv:
    """The simulator env, with its step cap and gamma threshold those of the loop (the loop decides)."""
    return PinchPotEnv(
        max_steps=max(int(max_actions), 1),
        gamma_threshold=gamma_threshold,
        observation=observation,
        rig=load_rig(rig) if rig else None,
    )


# Torch threads per evaluating process (see ``evaluate``): episodes are simulator-bound, so one
# thread costs little, and every process computes bit-identical actions.
EVAL_TORCH_THREADS = 1
# Worker state (one env and one policy per process).
_WORKER: dict = {}


def _init_worker(source, cfg: EvalConfig, cache_dir: str, threads: int | None = None) -> None:
    if threads is not None:
        torch.set_num_threads(max(1, threads))
    r = cfg.rollout
    env = make_env(r.max_actions, r.gamma_threshold, cfg.observation, cfg.rig) if source.needs_env else None
    _WORKER.update(source=source, env=env, cfg=cfg, cache_dir=cache_dir)


def _episode_job(job: tuple[GoalSpec, str]) -> dict:
    spec, out_dir = job
    w = _WORKER
    with perception_warnings_as_lines(f"{spec.name}: "):  # a camera's trouble: one line per episode
        return run_episode(w["env"], w["source"], spec, w["cfg"], out_dir, w["cache_dir"])


def run_episode(env, source, spec: GoalSpec, cfg: EvalConfig, out_dir, cache_dir, goal_ep=None) -> dict:
    """One evaluation episode; writes its clouds then its record (atomically) and returns the record.

    goal_ep: the goal demonstration (default: the demonstrator's run for ``spec``, cached in ``cache_dir``).
    """
    t0 = time.perf_counter()
    goal_ep = goal_episode(spec, cache_dir) if goal_ep is None else goal_ep
    goal = goal_ep.clouds[-1]
    result, env_seed, sub = source.episode(env, spec, goal_ep, cfg, cache_dir, cfg.device)
    record = {
        "policy": source.name,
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
    }
    if env is not None and env.observation != "oracle":
        # What the policy saw is the camera cloud; the clay itself, sampled as the oracle would see it:
        record["final_true"] = compare_clouds(
            env.world.sample_surface(len(goal), seed=0), goal, with_emd=True
        )
    keep = cfg.save_clouds and result.clouds is not None
    return ed.write_episode(out_dir, spec.name, record, result.clouds if keep else None, goal)


def evaluate(
    policy,
    out_dir: str | Path,
    cfg: EvalConfig | None = None,
    cache_dir: str | Path | None = None,
    progress: bool = True,
    executor: Executor | None = None,
) -> list[dict]:
    """Evaluate ``policy`` (run dir, ``"demonstrator"`` or factory) on every (goal, run); resumable.

    Returns the episode records in goal/run order (finished ones read from disk, new ones run).
    ``cache_dir`` holds the goal demonstrations (default ``out_dir/goals``; share it between evaluations).
    ``executor`` runs the episodes (``pinchbot.utils.executor``; default ``LocalExecutor(cfg.workers)``;
    a Ray cluster's workers need the run folder and ``out_dir`` on a shared file system).
    """
    cfg = cfg or EvalConfig()
    resolve_device(cfg.device, "eval.device")
    source = episode_source(policy)
    out_dir = Path(out_dir)
    with hold(out_dir, "the evaluation folder"):  # one evaluation (or robot run) per folder at a time
        out_dir.mkdir(parents=True, exist_ok=True)
        return _evaluate(source, out_dir, cfg, cache_dir, progress, executor)


def _evaluate(source, out_dir: Path, cfg: EvalConfig, cache_dir, progress: bool, executor) -> list[dict]:
    cache_dir = str(cache_dir or out_dir / ed.GOAL_CACHE)
    aside = ed.claim(out_dir, json.loads(json.dumps(cfg.fingerprint(source))))
    if aside is not None:
        print(f"{out_dir}: {source.name} has other weights than the results there; moved them to {aside}")
    specs = goal_specs(cfg.goals_cm, cfg.runs, cfg.heights_m, cfg.seed_base)
    records: dict[str, dict] = {}
    for s in specs:
        rec = ed.read_record(ed.episode_paths(out_dir, s.name)[0])
        if rec is not None:
            records[s.name] = rec
    todo = [s for s in specs if s.name not in records]
    bar = _progress(len(specs), len(records), progress, f"eval {out_dir.name}")
    # The policy runs single-threaded in this process as in the workers: torch's results depend on
    # the thread count in the last bits, and the clay amplifies that, so 1 and K workers agree.
    threads = torch.get_num_threads()
    jobs = [(s, str(out_dir)) for s in todo]
    init = (source, cfg, cache_dir, EVAL_TORCH_THREADS)
    try:
        if jobs:
            run = (executor or LocalExecutor(cfg.workers)).map_unordered
            for i, rec in run(_episode_job, jobs, initializer=_init_worker, initargs=init):
                records[todo[i].name] = rec
                _tick(bar, rec)
    finally:
        torch.set_num_threads(threads)
        if bar is not None:
            bar.close()
    write_eval_summary(out_dir)
    return [records[s.name] for s in specs]


def _progress(total: int, done: int, enabled: bool, desc: str):
    if not enabled:
        return None
    return tqdm(total=total, initial=done, desc=desc, unit="episode")


def _tick(bar, rec: dict) -> None:
    if bar is not None:
        bar.set_postfix(cd_mm=f"{rec['final']['cd_mm']:.1f}", n=rec["n_actions"])
        bar.update(1)
