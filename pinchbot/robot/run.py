"""One closed-loop episode on a robot, recorded in the evaluation records' layout, resumable.

:func:`run_on_robot` drives :class:`~pinchbot.robot.env.RealPinchEnv` with the one rollout loop
(:func:`pinchbot.control.rollout.rollout`, projection included) and writes, like ``pinchbot eval``,
``OUT/episodes/<name>.json`` (metrics, raw and executed actions, per-step CD / diameter, seeds; the
same keys) and ``OUT/episodes/<name>.npz`` (observed clouds and the goal), through the evaluation
folder's own layout module (passed in: ``pinchbot.eval.eval_dir``), plus what only a robot
has: per pinch the safety decision, the commanded waypoints and timings (``pinches``), refusals and
interruptions. While it runs, ``OUT/robot/<name>/`` journals every step (cloud, camera frames); after
Ctrl-C or a robot error ``OUT/episodes/<name>.partial.json`` holds the record up to the last
executed pinch, and the same command resumes the episode from there (the loop's cap, projection
start and sub-goal index continue from the executed count). A finished episode is not redone.
``stop_reason`` is the loop's ("gamma", "cap", "env"), or "refused" when a refused action ended it.
"""

from __future__ import annotations

import json
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from pinchbot.control.rollout import RolloutConfig, StepRecord, reset_policy, rollout, wasted_share
from pinchbot.metrics import chamfer_mm, compare_clouds
from pinchbot.robot.env import RealPinchEnv
from pinchbot.robot.interface import Robot, RobotError
from pinchbot.robot.journal import StepJournal
from pinchbot.utils.io import atomic_write_json


@dataclass
class EpisodeSpec:
    """Which episode: ``name`` (file stem), goal (N, 3) [m], cylinder height [m], seeds, and the
    evaluation fields it mirrors (``goal_cm``, ``run``, ``goal_seed``, ``goal_demo_actions``, and
    ``subgoals`` = [step, count] for a sub-goal policy)."""

    name: str
    goal: np.ndarray
    height_m: float
    env_seed: int | None
    policy_seed: int | None
    goal_cm: float | None = None
    run: int | None = None
    goal_seed: int | None = None
    goal_demo_actions: int | None = None
    subgoals: list | None = None


class _NotingPolicy:
    """Passes the policy through and tells the env each raw action (before projection)."""

    def __init__(self, policy, env: RealPinchEnv):
        self.policy, self.env = policy, env

    def __getattr__(self, name):
        return getattr(self.policy, name)

    def reset(self, seed=None):
        reset_policy(self.policy, seed)

    def select_action(self, obs):
        a = self.policy.select_action(obs)
        self.env.raw_action = np.asarray(a, dtype=np.float64)
        if not np.all(np.isfinite(self.env.raw_action)) and self.env.journal is not None:
            entry = {"step": self.env.n_actions, "status": "refused", "raw_action": None}
            entry["safety"] = {"ok": False, "refused": ["the policy returned NaN or inf; nothing moved"]}
            self.env.journal.append(entry)
        return a


class _OffsetSubgoals:
    def __init__(self, schedule, offset: int):
        self.schedule, self.offset = schedule, offset

    def at(self, n: int):
        return self.schedule.at(n + self.offset)


def partial_path(layout, out_dir, name: str) -> Path:
    """Where the record of an interrupted episode (up to its last executed pinch) is kept."""
    return layout.episode_paths(out_dir, name)[0].with_suffix(".partial.json")


def run_on_robot(
    robot: Robot,
    source,
    policy,
    spec: EpisodeSpec,
    out_dir,
    layout,
    cfg: RolloutConfig | None = None,
    subgoals=None,
    policy_name: str = "",
    save_clouds: bool = True,
    dry_run: bool = False,
) -> dict:
    """Run (or resume, or return the finished) episode ``spec``; returns its record.

    ``layout``: the evaluation folder's layout (``pinchbot.eval.eval_dir``: ``episode_paths``,
    ``read_record``, ``write_episode``), so these records are read and written as evaluation records.
    """
    cfg = cfg or RolloutConfig()
    t_start = time.perf_counter()
    json_path, _ = layout.episode_paths(out_dir, spec.name)
    partial = partial_path(layout, out_dir, spec.name)
    finished_record = layout.read_record(json_path)
    if finished_record is not None:
        return finished_record
    journal = StepJournal(Path(out_dir) / "robot" / spec.name)
    meta = {
        "policy": policy_name,
        "env_seed": spec.env_seed,
        "policy_seed": spec.policy_seed,
        "height_m": spec.height_m,
        "robot": robot.name,
        "rollout": asdict(cfg),
    }
    old = journal.read_meta()
    if old is not None and old != json.loads(json.dumps(meta)):
        raise ValueError(
            f"{journal.folder} journals an episode with other settings; use another --out to run a new one"
        )
    done = [e for e in journal.entries() if e["status"] == "executed"]
    k = len(done)
    env = RealPinchEnv(
        robot, source, max_steps=cfg.max_actions, gamma_threshold=cfg.gamma_threshold, journal=journal
    )
    options = {"height_m": spec.height_m, "goal_cloud": spec.goal}
    run_cfg, sub = cfg, subgoals
    if k:
        last = journal.arrays(done[-1]["index"])
        sim = {"occ": last["sim_occ"], "meta": done[-1]["sim_meta"]} if "sim_occ" in last else None
        options["resume"] = {
            "prev_action": done[-1]["prev_action"],
            "n_actions": k,
            "cloud": last["cloud"],
            "sim": sim,
        }
        proj = replace(cfg.projection, start_step=max(0, cfg.projection.start_step - k))
        run_cfg = replace(cfg, max_actions=max(cfg.max_actions - k, 1), projection=proj)
        sub = _OffsetSubgoals(subgoals, k) if subgoals is not None else None
    if old is None:
        journal.write_meta(meta)
    if k:
        journal.write_array("resumes", np.array([*_resumes(journal), k], dtype=np.int64))
    finished = k and (done[-1]["action"][7] > cfg.gamma_threshold or k >= cfg.max_actions)
    n_before = len(journal.entries())
    result = None
    try:
        if not finished:
            result = rollout(
                env, _NotingPolicy(policy, env), run_cfg, spec.env_seed, options, sub, spec.policy_seed
            )
    except (KeyboardInterrupt, RobotError, ValueError):
        atomic_write_json(partial, _journal_record(journal, spec, cfg, policy_name, robot, dry_run))
        raise
    record = _record(journal, n_before, result, spec, cfg, policy_name, robot, dry_run)
    record["wall_time_s"] = time.perf_counter() - t_start
    goal = np.asarray(spec.goal, np.float32)
    record = layout.write_episode(
        out_dir, spec.name, record, _clouds(journal, result) if save_clouds else None, goal
    )
    partial.unlink(missing_ok=True)
    return record


def _head(spec: EpisodeSpec, cfg: RolloutConfig, policy_name: str) -> dict:
    """The evaluation record's leading fields, in its order."""
    return {
        "policy": policy_name,
        "goal_cm": spec.goal_cm,
        "run": spec.run,
        "height_m": spec.height_m,
        "goal_seed": spec.goal_seed,
        "env_seed": spec.env_seed,
        "policy_seed": spec.policy_seed,
        "goal_demo_actions": spec.goal_demo_actions,
        "subgoals": spec.subgoals,
        "projection": asdict(cfg.projection),
    }


def _journal_step(e: dict, i: int) -> dict:
    """A journaled executed step as a StepRecord dict (projection details are not journaled)."""
    return asdict(
        StepRecord(
            step=i,
            raw_action=e["raw_action"] if e["raw_action"] is not None else e["safety"]["requested"],
            action=e["safety"]["requested"],
            projected=e["raw_action"] is not None and e["raw_action"][:2] != e["safety"]["requested"][:2],
            circle_radius_m=None,
            cd_mm=e["cd_mm"],
            emd_mm=None,
            diameter_mm=e["diameter_mm"],
            planning_time_s=0.0,
            execution_time_s=e["timings_s"]["plan_and_pinch"],
            torn=e["torn"],
        )
    )


def _record(journal, n_before, result, spec, cfg, policy_name, robot, dry_run) -> dict:
    entries = journal.entries()
    prior = [e for e in entries[:n_before] if e["status"] == "executed"]
    steps = [_journal_step(e, i) for i, e in enumerate(prior)]
    new = entries[n_before:]
    refused = [e for e in entries if e["status"] == "refused"]
    done = [e for e in entries if e["status"] == "executed"]
    stop_reason = "gamma" if done and done[-1]["action"][7] > cfg.gamma_threshold else "cap"
    if result is not None:
        for s, e in zip(result.steps, new):
            if e["status"] == "executed":
                steps.append({**asdict(s), "step": len(steps)})
        # A refusal ends the episode with nothing moved: say so (the loop only saw the env end it).
        stop_reason = "refused" if new and new[-1]["status"] == "refused" else result.stop_reason
    goal = np.asarray(spec.goal, dtype=np.float32)
    clouds = _clouds(journal, result)
    for i, s in enumerate(steps):  # journaled steps (before a resume) get their shape change from the clouds
        if s.get("shape_change_mm") is None and i + 1 < len(clouds):
            s["shape_change_mm"] = chamfer_mm(clouds[i], clouds[i + 1])
    initial = (
        result.initial
        if result is not None and not prior
        else compare_clouds(clouds[0], goal, cfg.emd_every_step)
    )
    final = result.final if result is not None else compare_clouds(clouds[-1], goal, with_emd=True)
    rec = _head(spec, cfg, policy_name)
    rec.update(
        n_actions=len(steps),
        stop_reason=stop_reason,
        n_projected=int(sum(bool(s["projected"]) for s in steps)),
        wasted_share=wasted_share(steps),
        initial=initial,
        final=final,
        steps=steps,
    )
    rec.update(_robot_fields(journal, robot, dry_run, refused))
    return rec


def _robot_fields(journal, robot, dry_run, refused) -> dict:
    entries = journal.entries()
    return {
        "robot": robot.name,
        "dry_run": bool(dry_run),
        "robot_config": asdict(robot.config),
        "resumed_at": _resumes(journal),
        "refused": [{"step": e["step"], "reasons": e["safety"]["refused"]} for e in refused],
        "interrupted": [
            {"step": e["step"], "phase": e.get("phase"), "error": e.get("error")}
            for e in entries
            if e["status"] == "interrupted"
        ],
        "pinches": [
            {k: e.get(k) for k in ("step", "status", "safety", "waypoints", "timings_s")} for e in entries
        ],
        "journal": str(journal.folder),
    }


def _resumes(journal) -> list[int]:
    r = journal.read_array("resumes")
    return [] if r is None else [int(v) for v in r]


def _clouds(journal, result) -> np.ndarray:
    """Initial cloud + the cloud after every executed pinch, from the journal."""
    entries = journal.entries()
    first = journal.read_array("initial_cloud")
    if first is None:
        first = result.clouds[0]
    after = [journal.arrays(e["index"])["cloud"] for e in entries if e["status"] == "executed"]
    return np.stack([first, *after]).astype(np.float32)


def _journal_record(journal, spec, cfg, policy_name, robot, dry_run) -> dict:
    """The record up to the last executed pinch, from the journal alone (after an interruption)."""
    entries = journal.entries()
    done = [e for e in entries if e["status"] == "executed"]
    rec = _head(spec, cfg, policy_name)
    rec.update(
        complete=False,  # read_record() never takes it for a finished episode
        n_actions=len(done),
        stop_reason="interrupted",
        steps=[_journal_step(e, i) for i, e in enumerate(done)],
    )
    rec.update(_robot_fields(journal, robot, dry_run, [e for e in entries if e["status"] == "refused"]))
    return rec
