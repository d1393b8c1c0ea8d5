"""``RealPinchEnv``: the pinch task on a robot (real or simulated), with ``PinchPot-v0``'s spaces.

Observation and action spaces are those of ``PinchPot-v0`` (``point_cloud`` (N, 3) [m], ``agent_pos``
(8,) the previous executed action, ``goal`` (N, 3) [m]; actions (8,) ``[x, y, z, Rx, Ry, Rz, d,
gamma]``), so :func:`pinchbot.control.rollout.rollout`, the projection and the evaluation records
drive it unchanged. The cloud comes from an injected :class:`~pinchbot.robot.sources.CloudSource`.

``step(action)``: the action is checked and its whole pinch planned first (:mod:`.safety`). A refused
action moves nothing: the episode ends there (``truncated``), ``info["refused"]`` gives the reasons,
and the refusal is journaled. Otherwise the robot runs the pinch, returns to the observation pose
and the source observes the clay (a dry-run robot keeps the first observation: nothing moved).
Ctrl-C or a robot error during a pinch stops the robot (motion stopped, gripper opened), journals
the interrupted step, and re-raises: the journal then holds every executed pinch, and
``reset(options={"resume": ...})`` continues from there.

Reset options: ``height_m`` (the cylinder; the simulator makes it, on the rig a person places it),
``goal_cloud`` (N, 3) [m] or ``goal_diameter_m`` (a demonstrator goal, as ``PinchPot-v0``), and
``resume`` ``{"prev_action": (8,), "n_actions": k, "cloud": (N, 3), "sim": snapshot or None}`` to
continue an interrupted episode.
"""

from __future__ import annotations

import time

import gymnasium as gym
import numpy as np

from pinchbot.frames import HOME_ACTION, N_POINTS
from pinchbot.metrics import bowl_diameter_mm, chamfer_mm
from pinchbot.robot.interface import Robot, RobotError
from pinchbot.robot.journal import StepJournal
from pinchbot.robot.sources import CloudSource
from pinchbot.sim.env import DEFAULT_HEIGHT_M, PinchPotEnv, reset_goal
from pinchbot.utils.io import validate_cloud

RESET_OPTIONS = {"height_m", "goal_cloud", "goal_diameter_m", "goal_seed", "resume"}


def pinchpot_spaces(n_points: int = N_POINTS) -> tuple[gym.Space, gym.Space]:
    """(action_space, observation_space) of ``PinchPot-v0`` with ``n_points`` points."""
    env = PinchPotEnv(n_points=n_points)
    return env.action_space, env.observation_space


class RealPinchEnv(gym.Env):
    """The pinch task through the robot interface. ``journal``: a :class:`StepJournal` the env writes
    every executed, refused or interrupted step to (None: nothing written)."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        robot: Robot,
        source: CloudSource,
        n_points: int = N_POINTS,
        max_steps: int = 100,
        gamma_threshold: float = 0.95,
        journal: StepJournal | None = None,
    ):
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        self.robot, self.source, self.journal = robot, source, journal
        self.n_points, self.max_steps, self.gamma_threshold = n_points, max_steps, gamma_threshold
        self.action_space, self.observation_space = pinchpot_spaces(n_points)
        self._goal = self._cloud = None
        self._prev = HOME_ACTION.copy()
        self._steps = 0
        self.raw_action = None  # the policy's action before projection, if the caller notes it

    @property
    def n_actions(self) -> int:
        """Pinches executed in this episode (resumed ones included)."""
        return self._steps

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - RESET_OPTIONS
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}")
        height = float(options.get("height_m", DEFAULT_HEIGHT_M))
        resume = options.get("resume")
        if resume is None:
            # As PinchPot-v0: the world's sampling seed is the reset seed itself when given.
            self.robot.new_clay(height, seed if seed is not None else int(self.np_random.integers(2**31)))
        self._goal = reset_goal(options, self.n_points, self.np_random)
        self._prev = HOME_ACTION.copy() if resume is None else np.asarray(resume["prev_action"], np.float32)
        self._steps = 0 if resume is None else int(resume["n_actions"])
        self.robot.move_to_observation()
        if resume is not None and resume.get("sim") is not None and hasattr(self.robot, "restore"):
            # The simulator continues exactly: its clay and sampling state as journaled, and the last
            # journaled cloud (on the rig the clay is simply there and is observed again).
            self.robot.restore({**resume["sim"], "pose": self.robot.state()})
            self._cloud = np.asarray(resume["cloud"], dtype=np.float32)
        else:
            self._cloud = self._observe()
        if resume is None and self.journal is not None:
            self.journal.write_array("initial_cloud", self._cloud)
        return self._obs(), {"height_m": height, "n_actions": self._steps, "torn": False}

    def step(self, action):
        if self._goal is None:
            raise RuntimeError("call reset() before step()")
        t0 = time.perf_counter()
        decision = self.robot.plan(action)
        entry = {"step": self._steps, "raw_action": _listed(self.raw_action), "safety": decision.to_dict()}
        if not decision.ok:
            entry.update(status="refused", waypoints=None)
            self._journal(entry)
            cd = chamfer_mm(self._cloud, self._goal)
            info = {
                "refused": decision.refused,
                "safety": decision.to_dict(),
                "n_actions": self._steps,
                "cd_mm": cd,
            }
            return self._obs(), -cd, False, True, info
        entry["waypoints"] = [w.to_dict() for w in decision.waypoints]
        phase = {"name": None}

        def on_segment(i, w):
            phase["name"] = w.phase

        try:
            self.robot.pinch(decision, on_segment)
        except (KeyboardInterrupt, RobotError, OSError) as e:
            self.robot.stop()
            entry.update(status="interrupted", phase=phase["name"], error=f"{type(e).__name__}: {e}")
            self._journal(entry)
            raise
        t1 = time.perf_counter()
        if not getattr(self.robot, "moves_nothing", False):  # a dry run: the clay is as observed
            self._cloud = self._observe()
        t2 = time.perf_counter()
        a = np.asarray(decision.action, dtype=np.float64)
        gamma = float(np.clip(a[7], -1.0, 1.0))
        self._prev = np.concatenate([a[:7], [gamma]]).astype(np.float32)
        self._steps += 1
        cd = chamfer_mm(self._cloud, self._goal)
        info = {k: v for k, v in self.robot.contact_info().items() if k != "executed_action"}
        info.update(n_actions=self._steps, cd_mm=cd, gamma_clipped=gamma != a[7], safety=decision.to_dict())
        entry.update(
            status="executed",
            action=a.tolist(),
            prev_action=self._prev.tolist(),
            cd_mm=cd,
            diameter_mm=bowl_diameter_mm(self._cloud),
            torn=info.get("torn"),
            timings_s={"plan_and_pinch": t1 - t0, "observe": t2 - t1},
        )
        self._journal(entry, cloud=self._cloud)
        terminated = bool(a[7] > self.gamma_threshold)
        truncated = bool(not terminated and self._steps >= self.max_steps)
        return self._obs(), -cd, terminated, truncated, info

    # ------------------------------------------------------------------ internals
    def _observe(self) -> np.ndarray:
        cloud = validate_cloud(self.source.observe(self.robot), "observed cloud", self.n_points)
        return cloud.astype(np.float32)

    def _journal(self, entry: dict, cloud=None) -> None:
        if self.journal is None:
            return
        arrays = {} if cloud is None else {"cloud": cloud}
        arrays.update(_frame_arrays(getattr(self.source, "last_frames", None)) if cloud is not None else {})
        snapshot = getattr(self.robot, "snapshot", None)
        if cloud is not None and snapshot is not None:
            snap = snapshot()
            arrays["sim_occ"] = snap["occ"]
            entry["sim_meta"] = snap["meta"]
        self.journal.append(entry, arrays)

    def _obs(self) -> dict:
        return {
            "point_cloud": self._cloud.astype(np.float32),
            "agent_pos": self._prev.astype(np.float32),
            "goal": self._goal.copy(),
        }


def _listed(a):
    return None if a is None else np.asarray(a, dtype=np.float64).tolist()


def _frame_arrays(frames) -> dict:
    """Numeric array attributes of camera frames as ``frame{i}_{name}`` (e.g. depth, color, intrinsics)."""
    out = {}
    for i, f in enumerate(frames or []):
        for name, value in vars(f).items() if hasattr(f, "__dict__") else []:
            if isinstance(value, np.ndarray) and value.dtype != object:
                out[f"frame{i}_{name}"] = value
    return out
