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

import hashlib
import json
import shutil
import time
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np

from pinchbot.control.rollout import RolloutConfig, StepRecord, reset_policy, rollout, wasted_share
from pinchbot.frames import N_POINTS
from pinchbot.metrics import chamfer_mm, compare_clouds
from pinchbot.perception.rig import rig_sha256
from pinchbot.robot.env import RealPinchEnv
from pinchbot.robot.interface import Robot, RobotError
from pinchbot.robot.journal import StepJournal
from pinchbot.utils.io import atomic_write_json
from pinchbot.utils.lock import hold

# A goal cloud with fewer points describes no bowl (its diameter and Chamfer distance are noise); a
# scanned or demonstrated goal has thousands.
MIN_GOAL_POINTS = 64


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
    identity: dict | None = None,
    say=print,
) -> dict:
    """Run (or resume, or return the finished) episode ``spec``; returns its record.

    ``layout``: the evaluation folder's layout (``pinchbot.eval.eval_dir``: ``episode_paths``,
    ``read_record``, ``write_episode``), so these records are read and written as evaluation records.
    ``identity``: what determines the policy's actions (``PolicySource.identity()``: a hash of its
    weights, config and normaliser; default: ``policy_name``). A finished or interrupted episode in
    ``out_dir`` is returned or resumed only when it was run with the same key (:func:`run_key`: that
    identity, the loop and robot settings, dry run or not, what the robot observed); any other is refused.
    """
    cfg = cfg or RolloutConfig()
    with hold(out_dir, "the run folder"):
        return _run_on_robot(
            robot, source, policy, spec, out_dir, layout, cfg, subgoals, policy_name, save_clouds, dry_run,
            run_key(robot, source, cfg, spec, dry_run, identity or {"name": policy_name}), say,
        )  # fmt: skip


def source_identity(source) -> dict:
    """What a cloud source observes: the oracle, or a rig (by its content, not its path)."""
    rig = getattr(source, "rig", None)
    if rig is None:
        return {"observation": "oracle"}
    return {"observation": "cameras", "rig_sha256": rig_sha256(rig)}


def run_key(robot, source, cfg: RolloutConfig, spec: EpisodeSpec, dry_run: bool, identity: dict) -> dict:
    """Everything that makes two runs of episode ``spec`` the same episode (the resume key)."""
    key = {
        "policy": identity,
        "env_seed": spec.env_seed,
        "policy_seed": spec.policy_seed,
        "height_m": spec.height_m,
        "goal_sha256": hashlib.sha256(np.asarray(spec.goal, np.float32).tobytes()).hexdigest(),
        "robot": robot.name,
        "robot_config": asdict(robot.config),
        "dry_run": bool(dry_run),
        "source": source_identity(source),
        "rollout": asdict(cfg),
    }
    return json.loads(json.dumps(key, default=str))


def _differences(old: dict, new: dict) -> str:
    """The top-level fields of two keys that differ, for the one-line refusal."""
    names = [k for k in sorted(set(old) | set(new)) if old.get(k) != new.get(k)]
    shown = []
    for k in names[:4]:
        a, b = old.get(k), new.get(k)
        shown.append(f"{k}: {a!r} -> {b!r}" if not isinstance(a, dict) and not isinstance(b, dict) else k)
    return ", ".join(shown)


def _run_on_robot(
    robot, source, policy, spec, out_dir, layout, cfg, subgoals, policy_name, save_clouds, dry_run, key, say
) -> dict:
    t_start = time.perf_counter()
    json_path, _ = layout.episode_paths(out_dir, spec.name)
    partial = partial_path(layout, out_dir, spec.name)
    finished_record = layout.read_record(json_path)
    if finished_record is not None:
        old_key = finished_record.get("run_key")
        if old_key == key:
            return finished_record
        what = _differences(old_key, key) if isinstance(old_key, dict) else "it has no run key (older record)"
        raise ValueError(
            f"{json_path} holds episode {spec.name} run with other settings ({what}); use another --out "
            "to run it with these"
        )
    journal = StepJournal(Path(out_dir) / "robot" / spec.name)
    meta = {
        "policy": policy_name,
        "env_seed": spec.env_seed,
        "policy_seed": spec.policy_seed,
        "height_m": spec.height_m,
        "robot": robot.name,
        "rollout": asdict(cfg),
        "run_key": key,
    }
    old = journal.read_meta()
    if old is not None and old != json.loads(json.dumps(meta)) and not journal.entries():
        shutil.rmtree(journal.folder)  # nothing ran under the old settings (e.g. refused at the start)
        old = None
    if old is not None and old != json.loads(json.dumps(meta)):
        what = _differences(old.get("run_key") or {}, key) if "run_key" in old else "an older journal"
        raise ValueError(
            f"{journal.folder} journals an episode with other settings ({what}); use another --out to run "
            "a new one"
        )
    done = [e for e in journal.entries() if e["status"] == "executed"]
    k = len(done)
    ended = bool(k) and (done[-1]["action"][7] > cfg.gamma_threshold or k >= cfg.max_actions)
    if k and not ended and _resume_would_differ(robot, policy):
        say(
            f"{spec.name}: restarting the simulated episode from its start instead of resuming it after "
            f"pinch {k}: the policy's sampling state (noise generator, action queue) is not journaled, so a "
            "resumed episode would differ from an uninterrupted one"
        )
        restarts = [*_journal_list(journal, "restarts"), k]
        shutil.rmtree(journal.folder)
        journal.write_meta(meta)
        journal.write_array("restarts", np.array(restarts, dtype=np.int64))
        old, done, k = meta, [], 0
    env = RealPinchEnv(
        robot,
        source,
        n_points=getattr(source, "n_points", N_POINTS),  # the source's clouds, whatever their size
        max_steps=cfg.max_actions,
        gamma_threshold=cfg.gamma_threshold,
        journal=journal,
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
    finished = ended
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
    record["run_key"] = key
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
        "restarted_after": _journal_list(journal, "restarts"),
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


def _journal_list(journal, name: str) -> list[int]:
    r = journal.read_array(name)
    return [] if r is None else [int(v) for v in r]


def _resumes(journal) -> list[int]:
    return _journal_list(journal, "resumes")


def _resume_would_differ(robot, policy) -> bool:
    """Whether resuming this episode could give other actions than the uninterrupted run: on a simulator
    (which restarts exactly from its seeds) with a policy whose next action depends on more than what
    the journal keeps (a diffusion policy's noise generator and action queue). The real clay cannot be
    restarted: a robot episode always resumes."""
    simulated = getattr(robot, "world", None) is not None
    return simulated and any(hasattr(policy, a) for a in ("generator", "predict_chunk"))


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
