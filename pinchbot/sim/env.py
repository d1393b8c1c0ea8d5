"""``PinchPot-v0``: the pinch-pottery task as a Gymnasium environment over the clay simulator.

Action (8,) in physical units ``[x, y, z, Rx, Ry, Rz, d, gamma]`` (m, deg; see ``pinchbot.frames``).
Actions outside the workspace are clipped (Rz is wrapped into the wrist window) and ``info``
says so; NaN or wrongly shaped actions raise ``ValueError``.

Observation dict:

* ``point_cloud`` (2048, 3) float32 [m]: the clay surface after the last pinch, robot base frame;
* ``agent_pos`` (8,) float32: the previous executed action (``HOME_ACTION`` before the first);
* ``goal`` (2048, 3) float32 [m]: the goal bowl.

``observation`` picks what ``point_cloud`` (and the reward) is computed from:

* ``"oracle"`` (default): 2048 area-uniform samples of the exact clay surface;
* ``"cameras"``: what the five-camera rig sees (``pinchbot.sim.cameras.SimCameras`` renders the
  D415-like RGB-D frames of ``rig``, ``pinchbot.perception.pipeline.fuse`` fuses them), from the
  observation pose; ``info["cd_true_mm"]`` then also gives the Chamfer distance of the true surface
  (an oracle sample, seed = the step number) to the goal, and ``info["shape_change_true_mm"]`` the
  CD between the true surface's samples before and after the pinch (what the oracle's
  ``shape_change_mm`` measures; between camera clouds it is another quantity: fused clouds are
  voxel-thinned and sensor-noisy).

The episode terminates when the executed action's gamma exceeds ``gamma_threshold`` (0.95) and
is truncated after ``max_steps`` (100) actions. Reward: minus the Chamfer distance to the goal [mm].

``reset(seed=..., options={...})`` options: ``height_m`` (initial cylinder, 5-8 cm; default 6 cm),
and a goal: ``goal_cloud`` (N, 3) [m] in the robot base frame (checked by
``utils.io.check_cloud_units``: a cloud in millimetres is refused), or ``goal_diameter_m``
(7-12 cm: the final state of a demonstrator run, with ``goal_seed``, default 0, from a 6 cm
cylinder, cached). Default goal: 10 cm.
"""

from __future__ import annotations

from functools import lru_cache

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from pinchbot.frames import HOME_ACTION, N_POINTS, WORKSPACE_HIGH, WORKSPACE_LOW
from pinchbot.metrics import chamfer_mm
from pinchbot.perception.pipeline import fuse
from pinchbot.perception.rig import Rig, default_rig
from pinchbot.sim.camera_episodes import observation_seed
from pinchbot.sim.cameras import NoiseModel, SimCameras
from pinchbot.sim.demonstrator import demonstrate
from pinchbot.sim.render import draw_cloud
from pinchbot.sim.world import ClayWorld, SimConfig, validate_action
from pinchbot.utils.io import check_cloud_units

DEFAULT_HEIGHT_M = 0.06
DEFAULT_GOAL_DIAMETER_M = 0.10
GOAL_HEIGHT_M = 0.06
OBSERVATIONS = ("oracle", "cameras")


@lru_cache(maxsize=64)
def demonstrator_goal(
    diameter_m: float, seed: int = 0, height_m: float = GOAL_HEIGHT_M, n_points: int = N_POINTS
) -> np.ndarray:
    """Final cloud (n, 3) [m] of a demonstrator run: a goal bowl of ``diameter_m`` (cached)."""

    cloud = demonstrate(height_m, diameter_m, seed=seed, n_points=n_points).clouds[-1]
    cloud.setflags(write=False)
    return cloud


def reset_goal(options: dict, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """The goal cloud (n_points, 3) float32 [m] of a reset's options, for every env of the task:
    ``goal_cloud`` (checked for units and workspace; resampled with ``rng`` to ``n_points``), else a
    demonstrator bowl of ``goal_diameter_m`` (default 10 cm) made with ``goal_seed`` (default 0)."""
    if options.get("goal_cloud") is not None:
        goal = check_cloud_units(options["goal_cloud"], "goal_cloud", in_workspace=True)
        if len(goal) != n_points:
            goal = goal[rng.choice(len(goal), n_points, replace=len(goal) < n_points)]
    else:
        diameter = float(options.get("goal_diameter_m", DEFAULT_GOAL_DIAMETER_M))
        goal = demonstrator_goal(round(diameter, 6), int(options.get("goal_seed", 0)), n_points=n_points)
    return np.asarray(goal, dtype=np.float32)


class PinchPotEnv(gym.Env):
    metadata = {"render_modes": ["rgb_array"], "render_fps": 2}

    def __init__(
        self,
        sim_config: SimConfig | None = None,
        n_points: int = N_POINTS,
        max_steps: int = 100,
        gamma_threshold: float = 0.95,
        render_mode: str | None = None,
        observation: str = "oracle",
        rig: Rig | None = None,
        camera_noise: NoiseModel | None = None,
        camera_seed: int = 0,
    ):
        if observation not in OBSERVATIONS:
            raise ValueError(f"observation must be one of {OBSERVATIONS}, got {observation!r}")
        self.observation = observation
        self.cameras = None
        if observation == "cameras":
            self.rig = rig or default_rig()
            self.cameras = SimCameras(self.rig, noise=camera_noise, seed=camera_seed)
        if max_steps < 1:
            raise ValueError(f"max_steps must be >= 1, got {max_steps}")
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.world = ClayWorld(sim_config)
        self.n_points = n_points
        self.max_steps = max_steps
        self.gamma_threshold = gamma_threshold
        self.render_mode = render_mode
        lo = np.concatenate([WORKSPACE_LOW, [-1.0]]).astype(np.float32)
        hi = np.concatenate([WORKSPACE_HIGH, [1.0]]).astype(np.float32)
        self.action_space = spaces.Box(lo, hi, dtype=np.float32)
        w = self.world
        extent = np.array(w.shape) * w.h
        cloud_lo = np.broadcast_to((w.origin - 0.01).astype(np.float32), (n_points, 3))
        cloud_hi = np.broadcast_to((w.origin + extent + 0.01).astype(np.float32), (n_points, 3))
        cloud_space = spaces.Box(cloud_lo.copy(), cloud_hi.copy(), dtype=np.float32)
        self.observation_space = spaces.Dict(
            {
                "point_cloud": cloud_space,
                "agent_pos": spaces.Box(lo, hi, dtype=np.float32),
                "goal": spaces.Box(cloud_lo.copy(), cloud_hi.copy(), dtype=np.float32),
            }
        )
        self._goal = None
        self._cloud = None
        self._prev = HOME_ACTION.copy()
        self._steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        options = dict(options or {})
        unknown = set(options) - {"height_m", "goal_cloud", "goal_diameter_m", "goal_seed"}
        if unknown:
            raise ValueError(f"unknown reset option(s) {sorted(unknown)}")
        height = float(options.get("height_m", DEFAULT_HEIGHT_M))
        # The world's sampling seed: the reset seed itself when given (so env and demonstrator
        # runs with one seed observe the same clouds), else drawn from the env's generator.
        self.world.reset(height, seed=seed if seed is not None else int(self.np_random.integers(2**31)))
        self._goal = reset_goal(options, self.n_points, self.np_random)
        self._prev = HOME_ACTION.copy()
        self._steps = 0
        if self.cameras is not None:  # (oracle mode leaves the env's random stream as it was)
            self._obs_seed = int(self.np_random.integers(2**31))
            self._true = self.world.sample_surface(self.n_points, seed=0)
        self._cloud = self._observe()
        return self._obs(), {
            "height_m": height,
            "n_actions": 0,
            "torn": False,
            "observation": self.observation,
        }

    def step(self, action):
        if self._goal is None:
            raise RuntimeError("call reset() before step()")
        a = validate_action(action)
        if a.shape != (8,):
            raise ValueError(f"PinchPot-v0 actions have shape (8,) [x,y,z,Rx,Ry,Rz,d,gamma], got {a.shape}")
        info = self.world.pinch(a)
        gamma = float(np.clip(a[7], -1.0, 1.0))
        self._prev = np.concatenate([info.pop("executed_action")[:7], [gamma]]).astype(np.float32)
        self._steps += 1
        self._cloud = self._observe()
        cd = chamfer_mm(self._cloud, self._goal)
        info.update(
            n_actions=self._steps, cd_mm=cd, gamma_clipped=gamma != a[7], observation=self.observation
        )
        if self.cameras is not None:
            before, self._true = self._true, self.world.sample_surface(self.n_points, seed=self._steps)
            info["cd_true_mm"] = chamfer_mm(self._true, self._goal)
            info["shape_change_true_mm"] = chamfer_mm(before, self._true)
        terminated = bool(a[7] > self.gamma_threshold)
        truncated = bool(not terminated and self._steps >= self.max_steps)
        return self._obs(), -cd, terminated, truncated, info

    def _observe(self) -> np.ndarray:
        """The clay cloud (n_points, 3) float32 [m] as this env observes it (oracle or cameras)."""
        if self.cameras is None:
            return self.world.sample_surface(self.n_points)
        seed = observation_seed(self._obs_seed, self._steps)
        return fuse(self.cameras.capture(self.world, seed=seed), self.rig, self.n_points, seed=seed)

    def _obs(self) -> dict:
        return {
            "point_cloud": self._cloud.astype(np.float32),
            "agent_pos": self._prev.astype(np.float32),
            "goal": self._goal.copy(),
        }

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        import io

        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig = plt.figure(figsize=(4, 4))
        draw_cloud(fig.add_subplot(projection="3d"), self._cloud, "oblique", f"after {self._steps} pinches")
        buf = io.BytesIO()
        fig.savefig(buf, format="raw", dpi=80)
        w, h = fig.canvas.get_width_height()
        plt.close(fig)
        return np.frombuffer(buf.getvalue(), dtype=np.uint8).reshape(h, w, -1)[..., :3].copy()
