"""The ONE closed-loop rollout: observe, ask the policy, project, execute, until gamma or the cap.

Works with any ``gymnasium.Env`` whose observation is the PinchPot dict (``point_cloud`` (N, 3) [m],
``agent_pos`` (8,) the previous action, ``goal`` (N, 3) [m]): the simulator ``PinchPot-v0`` and the
real-rig adapter alike. The policy is any object with ``reset()`` and ``select_action(obs) -> (8,)``
(physical units with gamma), e.g. a trained PinchBot policy or :class:`ReplayPolicy`.

The loop, not the environment, owns termination: it stops after the executed action whose
gamma > ``gamma_threshold`` (default 0.95), or after ``max_actions`` (default 100) executed actions.
Every executed action is counted exactly once (the reference's sub-goal script counted each twice).
The environment should be created with a step cap >= ``max_actions``; if it ends the episode
earlier by its own rule, the loop stops there and says so (``stop_reason = "env"``).
"""

from __future__ import annotations

import inspect
import time
from dataclasses import asdict, dataclass, field

import numpy as np

from pinchbot.config import check, from_dict
from pinchbot.control.projection import ProjectionConfig, project_action
from pinchbot.control.subgoals import SubgoalSchedule
from pinchbot.frames import ACTION_DIM
from pinchbot.metrics import SAMPLING_FLOOR_MM, bowl_diameter_mm, chamfer_mm, compare_clouds, emd_mm

STOP_GAMMA, STOP_CAP, STOP_ENV = "gamma", "cap", "env"


@dataclass
class RolloutConfig:
    """Closed-loop execution settings.

    gamma_threshold: stop after an executed action with gamma above this (paper 0.95).
    max_actions: cap on executed actions per episode (>= 1).
    emd_every_step: also compute the exact EMD to the goal after every action (~0.3-1 s each);
        the final state's EMD is always computed.
    keep_clouds: keep every observed cloud in the result (for filmstrips); costs (T+1)*N*3 floats.
    projection: collision projection settings (see :mod:`pinchbot.control.projection`).
    """

    gamma_threshold: float = 0.95
    max_actions: int = 100
    emd_every_step: bool = False
    keep_clouds: bool = True
    projection: ProjectionConfig = field(default_factory=ProjectionConfig)

    def __post_init__(self):
        check(
            -1.0 <= self.gamma_threshold < 1.0,
            f"rollout.gamma_threshold must be in [-1, 1), got {self.gamma_threshold}",
        )
        check(
            isinstance(self.max_actions, int) and self.max_actions >= 1,
            f"rollout.max_actions must be an integer >= 1, got {self.max_actions!r}",
        )
        if isinstance(self.projection, dict):
            self.projection = from_dict(ProjectionConfig, self.projection, "rollout.projection.")


@dataclass
class StepRecord:
    """One executed action. Actions are (8,) [m, deg, m, gamma]; metrics compare the cloud AFTER it
    with the goal; ``shape_change_mm`` is the CD between the clouds before and after it (a pinch that
    changes the shape by less than the sampling floor, ``pinchbot.metrics.SAMPLING_FLOOR_MM``, is
    indistinguishable from no pinch: :func:`wasted_share`). ``shape_change_true_mm``: the same on
    the true surface, where the world reports it (the simulator behind cameras:
    ``info["shape_change_true_mm"]``), else None."""

    step: int
    raw_action: list
    action: list
    projected: bool
    circle_radius_m: float | None
    cd_mm: float
    emd_mm: float | None
    diameter_mm: float
    planning_time_s: float
    execution_time_s: float
    torn: bool | None = None
    shape_change_mm: float | None = None
    shape_change_true_mm: float | None = None


def wasted_share(steps) -> float | None:
    """Share of executed actions (step dicts or :class:`StepRecord`) whose shape change is below the
    CD sampling floor: ``shape_change_true_mm`` where recorded (the true surface behind simulated
    cameras), else ``shape_change_mm``; None if the steps record neither (older episode files)."""

    def recorded(name: str) -> list:
        return [s.get(name) if isinstance(s, dict) else getattr(s, name) for s in steps]

    true = recorded("shape_change_true_mm")
    changes = true if true and all(c is not None for c in true) else recorded("shape_change_mm")
    if not changes or any(c is None for c in changes):
        return None
    return float(np.mean([c < SAMPLING_FLOOR_MM["cd"] for c in changes]))


@dataclass
class RolloutResult:
    """A finished episode.

    steps: one :class:`StepRecord` per executed action (``n_actions = len(steps)``).
    initial / final: :func:`pinchbot.metrics.compare_clouds` of the first / last cloud vs the goal
        (mm; the final one always with EMD).
    stop_reason: "gamma", "cap" or "env".
    clouds: (n_actions + 1, N, 3) float32 [m] observed clouds, or None without ``keep_clouds``.
    goal: (N, 3) float32 [m].
    """

    steps: list
    initial: dict
    final: dict
    stop_reason: str
    goal: np.ndarray
    clouds: np.ndarray | None = None

    @property
    def n_actions(self) -> int:
        return len(self.steps)

    @property
    def actions(self) -> np.ndarray:
        """(n_actions, 8) executed (projected) actions."""
        return np.array([s.action for s in self.steps], dtype=np.float64).reshape(-1, ACTION_DIM)

    def to_dict(self) -> dict:
        """JSON-able record (no clouds): metrics, actions, stop reason, counts."""
        return {
            "n_actions": self.n_actions,
            "stop_reason": self.stop_reason,
            "n_projected": int(sum(s.projected for s in self.steps)),
            "wasted_share": wasted_share(self.steps),
            "initial": self.initial,
            "final": self.final,
            "steps": [asdict(s) for s in self.steps],
        }


class ReplayPolicy:
    """Hands out a fixed action sequence (e.g. a demonstration's), with binary gamma.

    actions: (T, 7) physical actions, or (T, 8) with gamma. Without gamma, the last action gets +1
    and every other -1, as in a demonstration. After the sequence it repeats the last action.
    """

    def __init__(self, actions):
        a = np.asarray(actions, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] not in (7, 8) or len(a) == 0:
            raise ValueError(f"ReplayPolicy needs actions of shape (T, 7) or (T, 8), got {a.shape}")
        if a.shape[1] == 7:
            gamma = -np.ones((len(a), 1))
            gamma[-1] = 1.0
            a = np.concatenate([a, gamma], axis=1)
        self.actions = a
        self._t = 0

    def reset(self, seed: int | None = None) -> None:
        self._t = 0

    def select_action(self, obs: dict) -> np.ndarray:
        a = self.actions[min(self._t, len(self.actions) - 1)].copy()
        self._t += 1
        return a


def reset_policy(policy, seed: int | None) -> None:
    """``policy.reset(seed=seed)`` if it takes a seed, else ``policy.reset()``."""
    reset = policy.reset
    try:
        takes_seed = "seed" in inspect.signature(reset).parameters
    except (TypeError, ValueError):
        takes_seed = False
    reset(seed=seed) if takes_seed else reset()


def _check_action(a, step: int) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64).reshape(-1)
    if a.shape != (ACTION_DIM,):
        raise ValueError(
            f"policy returned an action of shape {a.shape} at step {step}; expected (8,) with gamma"
        )
    if not np.all(np.isfinite(a)):
        raise ValueError(f"policy returned a non-finite action at step {step}: {a.tolist()}")
    return a


def rollout(
    env,
    policy,
    cfg: RolloutConfig | None = None,
    seed: int | None = None,
    options: dict | None = None,
    subgoals: SubgoalSchedule | None = None,
    policy_seed: int | None = None,
) -> RolloutResult:
    """Run one closed-loop episode.

    env: a PinchPot-API ``gymnasium.Env``; reset with ``seed`` and ``options`` (e.g. ``height_m`` and
        ``goal_cloud``). policy: ``reset()`` / ``select_action(obs)``, reset with ``policy_seed``
        (defaults to ``seed``). subgoals: when given, ``obs["subgoals"]`` (S, N, 3) is added for
        sub-goal-conditioned policies.
    """
    cfg = cfg or RolloutConfig()
    obs, info = env.reset(seed=seed, options=options)
    reset_policy(policy, seed if policy_seed is None else policy_seed)
    goal = np.asarray(obs["goal"], dtype=np.float32)
    cloud = np.asarray(obs["point_cloud"], dtype=np.float32)
    initial = compare_clouds(cloud, goal, with_emd=cfg.emd_every_step)
    clouds = [cloud] if cfg.keep_clouds else None
    steps: list[StepRecord] = []
    stop_reason = STOP_CAP
    while len(steps) < cfg.max_actions:
        n = len(steps)
        policy_obs = dict(obs)
        if subgoals is not None:
            policy_obs["subgoals"] = subgoals.at(n)
        t0 = time.perf_counter()
        raw = _check_action(policy.select_action(policy_obs), n)
        proj = project_action(raw, cloud, step=n, cfg=cfg.projection)
        t1 = time.perf_counter()
        obs, _reward, terminated, truncated, info = env.step(proj.action)
        t2 = time.perf_counter()
        before, cloud = cloud, np.asarray(obs["point_cloud"], dtype=np.float32)
        if clouds is not None:
            clouds.append(cloud)
        steps.append(
            StepRecord(
                step=n,
                raw_action=raw.tolist(),
                action=proj.action.tolist(),
                projected=proj.fired,
                circle_radius_m=None if np.isnan(proj.radius_m) else proj.radius_m,
                cd_mm=chamfer_mm(cloud, goal),
                emd_mm=emd_mm(cloud, goal) if cfg.emd_every_step else None,
                diameter_mm=bowl_diameter_mm(cloud),
                planning_time_s=t1 - t0,
                execution_time_s=t2 - t1,
                torn=_torn(info),
                shape_change_mm=chamfer_mm(before, cloud),
                shape_change_true_mm=_float_or_none(info.get("shape_change_true_mm")),
            )
        )
        if proj.action[7] > cfg.gamma_threshold:
            stop_reason = STOP_GAMMA
            break
        if len(steps) >= cfg.max_actions:
            stop_reason = STOP_CAP
            break
        if terminated or truncated:
            stop_reason = STOP_ENV
            break
    final = compare_clouds(cloud, goal, with_emd=True)
    return RolloutResult(
        steps=steps,
        initial=initial,
        final=final,
        stop_reason=stop_reason,
        goal=goal,
        clouds=np.stack(clouds) if clouds is not None else None,
    )


def score_episode(
    clouds,
    actions,
    goal,
    emd_every_step: bool = False,
    gamma_threshold: float = RolloutConfig.gamma_threshold,
) -> RolloutResult:
    """Score a recorded trajectory (e.g. the demonstrator's own run) like a rollout.

    clouds: (T+1, N, 3) [m]; actions: (T, 7) or (T, 8) executed actions (binary gamma is added to 7-D
    ones); goal: (N, 3) [m]. Nothing is projected; planning and execution times are 0. The episode
    "stopped by gamma" when its last action's gamma exceeds ``gamma_threshold`` (the loop's rule).
    """
    clouds = np.asarray(clouds, dtype=np.float32)
    acts = ReplayPolicy(actions).actions
    if len(clouds) != len(acts) + 1:
        raise ValueError(
            f"score_episode needs one more cloud than actions, got {len(clouds)} and {len(acts)}"
        )
    goal = np.asarray(goal, dtype=np.float32)
    steps = [
        StepRecord(
            step=t,
            raw_action=a.tolist(),
            action=a.tolist(),
            projected=False,
            circle_radius_m=None,
            cd_mm=chamfer_mm(c, goal),
            emd_mm=emd_mm(c, goal) if emd_every_step else None,
            diameter_mm=bowl_diameter_mm(c),
            planning_time_s=0.0,
            execution_time_s=0.0,
            shape_change_mm=chamfer_mm(b, c),
        )
        for t, (a, b, c) in enumerate(zip(acts, clouds[:-1], clouds[1:]))
    ]
    return RolloutResult(
        steps=steps,
        initial=compare_clouds(clouds[0], goal, with_emd=emd_every_step),
        final=compare_clouds(clouds[-1], goal, with_emd=True),
        stop_reason=STOP_GAMMA if acts[-1, 7] > gamma_threshold else STOP_CAP,
        goal=goal,
        clouds=clouds,
    )


def _float_or_none(x) -> float | None:
    return None if x is None else float(x)


def _torn(info) -> bool | None:
    """The world's tearing flag if it reports one (sim: ``info["torn"]``), else None."""
    if isinstance(info, dict) and "torn" in info:
        return bool(np.any(info["torn"]))
    return None
