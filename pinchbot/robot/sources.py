"""Where an observation's cloud comes from: an injected ``CloudSource`` (``observe(robot) -> (N, 3)``).

* :class:`SimOracleSource`: the simulator's own surface samples, exactly what ``PinchPot-v0``
  observes (seeded by the world, so an episode is reproducible bit for bit).
* :class:`PerceptionSource`: the perception pipeline: capture every camera of the rig (the wrist
  camera through the TCP pose at capture) and fuse them into one cloud. With a simulator robot it
  renders the rig's cameras in the simulator; with the Franka it reads the RealSense cameras.

``last_frames`` holds the camera frames of the last observation (None for the oracle), so a run can
record them.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from pinchbot.frames import N_POINTS, pose_matrix, tool_rotation
from pinchbot.perception.pipeline import fuse
from pinchbot.perception.realsense import RealSenseSource
from pinchbot.perception.rig import load_rig
from pinchbot.sim.cameras import SimCameras


class CloudSource(Protocol):
    last_frames: list | None

    def observe(self, robot) -> np.ndarray:
        """The clay now, (N, 3) float32 [m], robot base frame (the robot is at the observation pose)."""


def _world(robot):
    world = getattr(robot, "world", None)
    if world is None:
        raise ValueError(f"the {robot.name} robot has no simulator world to observe; use --rig RIG.yaml")
    return world


class SimOracleSource:
    """Surface samples of the simulated clay (``ClayWorld.sample_surface``), ``n_points`` of them."""

    def __init__(self, n_points: int = N_POINTS):
        self.n_points = n_points
        self.last_frames = None

    def observe(self, robot) -> np.ndarray:
        return _world(robot).sample_surface(self.n_points)


def tcp_transform(robot) -> np.ndarray:
    """T_base_ee (4, 4) of the robot's TCP now [m] (for the wrist camera's extrinsics)."""
    pose = robot.state()
    return pose_matrix(pose.position_m, tool_rotation(*pose.euler_deg))


class PerceptionSource:
    """Camera frames -> fused cloud through ``pinchbot.perception`` (RealSense, or rendered in the
    simulator when the robot has a world). ``rig``: path of the rig file (intrinsics, extrinsics,
    clay thresholds)."""

    def __init__(self, rig, n_points: int = N_POINTS, seed: int = 0, simulated: bool = False):
        self.rig = load_rig(rig)
        self._fuse = fuse
        self.n_points, self.seed = n_points, seed
        self.simulated = simulated
        self._cameras = SimCameras(self.rig) if simulated else RealSenseSource(self.rig)
        self.last_frames = None

    def observe(self, robot) -> np.ndarray:
        t = tcp_transform(robot)
        if self.simulated:
            frames = self._cameras.capture(_world(robot), T_base_ee=t)
        else:
            frames = self._cameras.capture(T_base_ee=t)
        self.last_frames = frames
        return np.asarray(
            self._fuse(frames, self.rig, n_points=self.n_points, seed=self.seed), dtype=np.float32
        )
