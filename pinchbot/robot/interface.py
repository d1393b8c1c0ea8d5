"""The robot interface: one small class the simulator and the Franka both implement.

A backend implements five things: :meth:`Robot.state` (where the TCP and the fingers are),
:meth:`Robot.execute` (run a checked waypoint sequence), :meth:`Robot.stop` (stop motion, open the
gripper), and for kinesthetic teaching :meth:`Robot.set_hand_guiding` and :meth:`Robot.grasp`. Home,
the observation pose and one pinch are built on them here, from the primitive's plans, always
through the safety checks (:mod:`pinchbot.robot.safety`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod

from pinchbot.robot.config import RobotConfig
from pinchbot.robot.primitive import Pose, Waypoint, observation_pose, plan_move
from pinchbot.robot.safety import SafetyDecision, check_action, check_waypoints


class RobotError(RuntimeError):
    """The robot reported an error (reflex, lost connection, failed grasp...) or a refusal."""


class RefusedError(RobotError):
    """The safety limits refused a motion before anything moved: the settings (robot config, overrides)
    ask for it, so running the same command again would be refused again."""


class Robot(ABC):
    """A pinching robot. ``config`` holds the primitive and the safety limits."""

    name = "robot"

    def __init__(self, config: RobotConfig):
        self.config = config

    # ------------------------------------------------------------ backends
    @abstractmethod
    def state(self) -> Pose:
        """The TCP position [m], Euler angles [deg] (action convention) and gripper width [m] now."""

    @abstractmethod
    def execute(self, waypoints: list[Waypoint], on_segment=None) -> None:
        """Run the segments in order (already checked); ``on_segment(i, waypoint)`` is called before
        each. Raises :class:`RobotError` on a robot error (the caller then calls :meth:`stop`)."""

    @abstractmethod
    def stop(self) -> None:
        """Stop any motion now and open the gripper (best effort; never raises for a stopped robot)."""

    @abstractmethod
    def set_hand_guiding(self, enabled: bool) -> None:
        """Let a person move the arm by hand (kinesthetic teaching), or hold it again."""

    @abstractmethod
    def grasp(self, width_m: float, speed_m_s: float, force_n: float) -> float:
        """Close the gripper towards ``width_m`` with the force limit; returns the width reached [m]."""

    def new_clay(self, height_m: float, seed: int | None = None) -> None:
        """A fresh cylinder is on the stage (the simulator makes one; on the rig a person does)."""
        return None

    def contact_info(self) -> dict:
        """What the backend knows about the last pinch's contact (the simulator: moved volume, tearing)."""
        return {}

    # ------------------------------------------------------------ built on them
    def plan(self, action) -> SafetyDecision:
        """Check ``action`` and plan its pinch from the current pose; nothing moves."""
        return check_action(action, self.config, self.state())

    def pinch(self, decision: SafetyDecision, on_segment=None) -> None:
        """Execute one checked pinch (refused decisions raise before anything moves)."""
        if not decision.ok:
            raise RefusedError(f"refused: {'; '.join(decision.refused)}")
        self.execute(decision.waypoints, on_segment)

    def move_to(self, phase: str, target: Pose) -> list[Waypoint]:
        """Go to ``target`` (checked like a pinch: box and speeds); returns the executed segments."""
        wps, refused, _ = check_waypoints(
            plan_move(phase, target, self.config.primitive, self.state()), self.config.safety, self.state()
        )
        if refused:
            raise RefusedError(f"{phase} refused: {'; '.join(refused)}")
        self.execute(wps)
        return wps

    def home(self) -> list[Waypoint]:
        p = self.config.primitive
        return self.move_to("home", Pose.of(p.home_position_m, (0.0, 0.0, 0.0), p.open_m))

    def move_to_observation(self) -> list[Waypoint]:
        return self.move_to("observe", observation_pose(self.config.primitive))
