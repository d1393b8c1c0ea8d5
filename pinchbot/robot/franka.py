"""The Franka backend, on franky-control (``pip install 'pinchbot[franka]'``).

Why franky: it is maintained, on PyPI as binary wheels that bundle libfranka (no C++ build on the lab
PC), and gives what the primitive needs at the Python level: Cartesian waypoint motions with a
minimum duration and per-motion dynamics limits (Ruckig trajectories, so no jerky 1 kHz loop in
Python), the gripper's force-limited grasp, guiding mode for kinesthetic teaching, and error
recovery. ``pylibfranka`` (the official bindings) exposes only the 1 kHz control loop, so each of
these would be our own real-time code.

The command construction is pure (:func:`arm_motion`, :func:`gripper_command`) and tested against
franky's own types without a robot; :class:`FrankaRobot` only sends them. Everything that needs the
arm is in the hardware checklist of docs/deployment.md. NOTHING HERE HAS BEEN RUN ON A REAL FRANKA.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np

from pinchbot.frames import pose_matrix, tool_euler_deg, tool_rotation
from pinchbot.robot.config import RobotConfig
from pinchbot.robot.interface import Robot, RobotError
from pinchbot.robot.primitive import ARM, GRIPPER, Pose, Waypoint

# The Panda's Cartesian limits (libfranka docs): used to turn a speed limit into franky's relative
# dynamics factor when no robot is connected (FrankaRobot reads the robot's own values).
PANDA_TRANSLATION_VELOCITY_M_S = 1.7
PANDA_ROTATION_VELOCITY_RAD_S = 2.5
POLL_S = 0.05  # how often a running command is polled (Ctrl-C latency) [s]


def import_franky():
    try:
        import franky
    except ImportError as e:
        raise ImportError(
            f"the Franka backend needs franky-control ({e}): pip install 'pinchbot[franka]'"
        ) from e
    return franky


def velocity_factor(cfg: RobotConfig, translation_limit_m_s: float, rotation_limit_rad_s: float) -> float:
    """franky's relative velocity factor (0, 1] that keeps the PEAK speed of a move within the safety
    limits (the safety checks bound each segment's mean speed)."""
    s = cfg.safety
    f = min(
        s.max_linear_speed_m_s / translation_limit_m_s,
        np.deg2rad(s.max_angular_speed_deg_s) / rotation_limit_rad_s,
        1.0,
    )
    return float(max(f, 1e-3))


def arm_motion(
    w: Waypoint,
    cfg: RobotConfig,
    translation_limit_m_s: float = PANDA_TRANSLATION_VELOCITY_M_S,
    rotation_limit_rad_s: float = PANDA_ROTATION_VELOCITY_RAD_S,
):
    """One arm segment -> a ``franky.CartesianWaypointMotion`` to the TCP target, absolute in the base
    frame, taking at least ``duration_s``, for the TCP frame ``franka.tcp_from_ee_m`` away from the
    end effector configured in Desk."""
    franky = import_franky()
    if w.kind != ARM:
        raise ValueError(f"arm_motion needs an arm segment, got {w.kind!r} ({w.phase})")
    f = velocity_factor(cfg, translation_limit_m_s, rotation_limit_rad_s)
    target = franky.RobotPose(franky.Affine(pose_matrix(w.position_m, tool_rotation(*w.euler_deg))))
    waypoint = franky.CartesianWaypoint(
        target,
        reference_type=franky.ReferenceType.Absolute,
        relative_dynamics_factor=franky.RelativeDynamicsFactor(f, f, f),
        minimum_time=franky.Duration(int(round(1000 * w.duration_s))),
    )
    ee = np.eye(4)
    ee[:3, 3] = cfg.franka.tcp_from_ee_m
    return franky.CartesianWaypointMotion([waypoint], ee_frame=franky.Affine(ee))


@dataclass(frozen=True)
class GripperCommand:
    """A call on ``franky.Gripper``: ``method`` ("grasp" or "move") with keyword arguments (m, m/s, N)."""

    method: str
    kwargs: dict


def gripper_command(w: Waypoint, cfg: RobotConfig, from_gap_m: float) -> GripperCommand:
    """A gripper segment -> the franky call: a force-limited ``grasp`` to d when closing with a force,
    else a ``move`` to the width, at the speed that takes ``duration_s``."""
    if w.kind != GRIPPER:
        raise ValueError(f"gripper_command needs a gripper segment, got {w.kind!r} ({w.phase})")
    speed = abs(from_gap_m - w.gap_m) / w.duration_s if w.duration_s > 0 else cfg.primitive.open_speed_m_s
    speed = float(min(max(speed, 1e-3), cfg.safety.max_gripper_speed_m_s))
    if w.force_n is not None:
        eps = cfg.primitive.grasp_epsilon_m
        return GripperCommand(
            "grasp",
            {
                "width": float(w.gap_m),
                "speed": speed,
                "force": float(w.force_n),
                "epsilon_inner": eps,
                "epsilon_outer": eps,
            },
        )
    return GripperCommand("move", {"width": float(w.gap_m), "speed": speed})


class FrankaRobot(Robot):
    """A Franka Panda with the soft pinch fingers, over franky. Connects on construction."""

    name = "franka"

    def __init__(self, config: RobotConfig):
        super().__init__(config)
        franky = import_franky()
        self._franky = franky
        f = config.franka
        rt = franky.RealtimeConfig.Enforce if f.realtime else franky.RealtimeConfig.Ignore
        try:
            self._robot = franky.Robot(f.hostname, realtime_config=rt)
            self._gripper = franky.Gripper(f.hostname)
        except Exception as e:  # franky raises NetworkException and others
            raise RobotError(f"cannot connect to the Franka at {f.hostname}: {e}") from e
        self._robot.recover_from_errors()
        self._robot.relative_dynamics_factor = f.relative_dynamics_factor
        self._robot.set_collision_behavior(f.collision_torque_nm, f.collision_force_n)
        ee = np.eye(4)
        ee[:3, 3] = f.tcp_from_ee_m
        self._tcp_from_ee = franky.Affine(ee)

    def state(self) -> Pose:
        ee = self._robot.current_cartesian_state.pose.end_effector_pose
        tcp = np.asarray((ee * self._tcp_from_ee).matrix)
        return Pose.of(tcp[:3, 3], tool_euler_deg(tcp[:3, :3]), self._gripper.width)

    def execute(self, waypoints: list[Waypoint], on_segment=None) -> None:
        gap = self.state().gap_m
        limits = (self._robot.translation_velocity_limit, self._robot.rotation_velocity_limit)
        for i, w in enumerate(waypoints):
            if on_segment is not None:
                on_segment(i, w)
            # Asynchronous commands polled every POLL_S: a blocking call into libfranka would hold
            # Ctrl-C until the move ended; this way the caller's stop() comes within POLL_S.
            try:
                if w.kind == ARM:
                    self._robot.move(arm_motion(w, self.config, *_limit_values(limits)), asynchronous=True)
                    while not self._robot.join_motion(POLL_S):
                        pass
                elif w.kind == GRIPPER:
                    cmd = gripper_command(w, self.config, gap)
                    future = getattr(self._gripper, f"{cmd.method}_async")(**cmd.kwargs)
                    while not future.wait(POLL_S):
                        pass
                    gap = w.gap_m
                else:
                    time.sleep(w.duration_s)
            except (self._franky.Exception, self._franky.GripperException) as e:
                raise RobotError(f"{w.phase}: {type(e).__name__}: {e}") from e

    def stop(self) -> None:
        p = self.config.primitive
        steps = (
            ("stop the arm", self._robot.stop),
            ("stop the gripper", self._gripper.stop),
            ("recover from errors", self._robot.recover_from_errors),
            ("open the gripper", lambda: self._gripper.move(p.open_m, p.open_speed_m_s)),
        )
        for what, call in steps:  # every step is tried, whatever failed before it
            try:
                call()
            except Exception as e:  # franky raises several types; a stop must not raise
                warnings.warn(f"Franka stop: could not {what}: {e}", RuntimeWarning, stacklevel=2)

    def set_hand_guiding(self, enabled: bool) -> None:
        # Unlock all six Cartesian directions (and the elbow) while the guiding buttons are held.
        self._robot.set_guiding_mode([bool(enabled)] * 6, bool(enabled))

    def grasp(self, width_m: float, speed_m_s: float, force_n: float) -> float:
        eps = 1.0  # a taught squeeze stops wherever the clay does; the width is read back
        try:
            self._gripper.grasp(width_m, speed_m_s, force_n, eps, eps)
        except self._franky.GripperException as e:
            raise RobotError(f"grasp: {e}") from e
        return float(self._gripper.width)


def _limit_values(limits) -> tuple[float, float]:
    """The robot's (translation [m/s], rotation [rad/s]) velocity limits (franky ``DynamicsLimit``s)."""
    t, r = (float(lim.get()) if hasattr(lim, "get") else float(lim) for lim in limits)
    return t, r
