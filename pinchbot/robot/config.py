"""Robot settings: the pinch primitive (durations, speeds, force), the safety limits, the Franka link.

Presets: ``pinchbot/configs/robot-franka.yaml`` (the real rig: conservative speeds, refuses what it
cannot execute safely) and ``robot-sim.yaml`` (the simulator's own rules: clip to the workspace and
wrap Rz like ``PinchPot-v0``, so an episode through the robot interface is the one ``pinchbot eval``
runs). Load with ``load_robot_config("robot-franka", ["safety.max_linear_speed_m_s=0.1"])``.

Units: metres, seconds, degrees, newtons; positions in the robot base frame (``pinchbot.frames``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from pinchbot.config import check, load_config
from pinchbot.frames import (
    HOME_ACTION,
    OBSERVATION_POSITION_M,
    STAGE_TOP_Z_M,
    WORKSPACE_HIGH,
    WORKSPACE_LOW,
)

MODES = ("refuse", "clip")
BACKENDS = ("sim", "franka")


@dataclass
class PrimitiveConfig:
    """One pinch as the reference runs it, and the moves around it.

    open_m: gripper opening while approaching and retracting (4 cm).
    approach_m: the intermediate pose lies this far back along the tool's approach axis (5.5 cm).
    force_n: grasp force limit while closing to d (60 N).
    close_speed_m_s / open_speed_m_s: gripper width change rate closing / opening.
    grasp_epsilon_m: franky's grasp tolerance (a squeeze that stops short of d is not an error: the
        width actually reached is read back and recorded).
    wait_s: dwell with the fingers closed.
    rotate_s: duration of each wrist-rotation step at the observation pose.
    travel_s: observation pose <-> intermediate pose.
    approach_s / retract_s: intermediate pose <-> pinch pose along the approach axis.
    home_s: any pose -> home or observation pose.
    wrist_step_max_deg: a wrist turn is cut into steps of at most this much Rz, walking inside the Rz
        window (a Cartesian orientation move takes the shortest rotation, which for a turn beyond 180
        deg would go the wrong way, through the wrist's gap). From the observation pose's Rz 0 this
        puts the reference's intermediate Rz before every target below -100 deg.
    observation_position_m / observation_rz_deg: where the wrist camera looks down into the bowl.
    home_position_m: the home pose (``HOME_ACTION``), pointing straight down at Rz 0.
    teach_close_width_m: width the gripper closes towards when a person records a pinch (it stops
        where the clay resists, at the force limit).
    """

    open_m: float = 0.04
    approach_m: float = 0.055
    force_n: float = 60.0
    close_speed_m_s: float = 0.02
    open_speed_m_s: float = 0.05
    grasp_epsilon_m: float = 0.04
    wait_s: float = 1.0
    rotate_s: float = 2.0
    travel_s: float = 3.0
    approach_s: float = 2.0
    retract_s: float = 2.0
    home_s: float = 4.0
    wrist_step_max_deg: float = 100.0
    observation_position_m: tuple = OBSERVATION_POSITION_M
    observation_rz_deg: float = 0.0
    home_position_m: tuple = tuple(float(v) for v in HOME_ACTION[:3])
    teach_close_width_m: float = 0.002

    def __post_init__(self):
        self.observation_position_m = tuple(float(v) for v in self.observation_position_m)
        self.home_position_m = tuple(float(v) for v in self.home_position_m)
        check(0 < self.open_m <= 0.08, f"primitive.open_m must be in (0, 0.08] m, got {self.open_m}")
        check(self.approach_m > 0, f"primitive.approach_m must be > 0 m, got {self.approach_m}")
        check(self.force_n > 0, f"primitive.force_n must be > 0 N, got {self.force_n}")
        for name in ("close_speed_m_s", "open_speed_m_s", "rotate_s", "travel_s", "approach_s"):
            check(getattr(self, name) > 0, f"primitive.{name} must be > 0, got {getattr(self, name)}")
        for name in ("retract_s", "home_s", "grasp_epsilon_m"):
            check(getattr(self, name) > 0, f"primitive.{name} must be > 0, got {getattr(self, name)}")
        check(self.wait_s >= 0, f"primitive.wait_s must be >= 0 s, got {self.wait_s}")
        check(
            10.0 <= self.wrist_step_max_deg < 180.0,
            f"primitive.wrist_step_max_deg must be in [10, 180) deg, got {self.wrist_step_max_deg}",
        )
        check(len(self.observation_position_m) == 3, "primitive.observation_position_m needs x, y, z [m]")
        check(len(self.home_position_m) == 3, "primitive.home_position_m needs x, y, z [m]")
        check(
            0 <= self.teach_close_width_m < self.open_m,
            f"primitive.teach_close_width_m must be in [0, open_m), got {self.teach_close_width_m}",
        )


@dataclass
class SafetyConfig:
    """Checked before anything moves; see :mod:`pinchbot.robot.safety`.

    action_low / action_high: bounds of the 7 physical action dims ``[x, y, z, Rx, Ry, Rz, d]``
        (m, deg); Rz is compared after wrapping into the window. ``on_out_of_box`` says what happens
        to an action outside them: "clip" (into the bounds, as the simulator does) or "refuse".
    box_low_m / box_high_m: every commanded TCP position (pinch, intermediate, observation, home...)
        must lie in this box; never clipped (a waypoint outside is refused).
    min_tcp_height_m / min_fingertip_height_m: the pinch TCP and the lowest fingertip (``tip_m``
        below the TCP along the approach axis) must be at least this high above the stage top;
        ``on_too_low`` "refuse" or "clip" (raise z until both hold).
    tip_m: how far the fingertips reach below the TCP along the approach axis [m].
    on_rz_gap: an Rz in the wrist's unreachable gap (207, 243) deg: "clip" to the nearest window
        edge (the reference's rule) or "refuse".
    max_linear_speed_m_s / max_angular_speed_deg_s / max_gripper_speed_m_s: mean speed of each
        segment (distance / duration); ``on_too_fast`` "clip" stretches the segment's duration to
        the limit, "refuse" refuses the action.
    max_force_n: the grasp force may not exceed this (a config above it is rejected at load).
    NaN or inf actions are always refused.
    """

    action_low: tuple = tuple(float(v) for v in WORKSPACE_LOW)
    action_high: tuple = tuple(float(v) for v in WORKSPACE_HIGH)
    on_out_of_box: str = "clip"
    box_low_m: tuple = (0.40, -0.25, STAGE_TOP_Z_M - 0.012)
    box_high_m: tuple = (0.85, 0.25, 0.45)
    min_tcp_height_m: float = 0.012
    min_fingertip_height_m: float = 0.002
    tip_m: float = 0.012
    on_too_low: str = "refuse"
    on_rz_gap: str = "clip"
    max_linear_speed_m_s: float = 0.25
    max_angular_speed_deg_s: float = 120.0
    max_gripper_speed_m_s: float = 0.1
    on_too_fast: str = "clip"
    max_force_n: float = 70.0

    def __post_init__(self):
        for name in ("action_low", "action_high"):
            setattr(self, name, tuple(float(v) for v in getattr(self, name)))
            check(len(getattr(self, name)) == 7, f"safety.{name} needs 7 values [x,y,z,Rx,Ry,Rz,d]")
        for name in ("box_low_m", "box_high_m"):
            setattr(self, name, tuple(float(v) for v in getattr(self, name)))
            check(len(getattr(self, name)) == 3, f"safety.{name} needs x, y, z [m]")
        check(
            all(lo < hi for lo, hi in zip(self.action_low, self.action_high)),
            "safety.action_low must be below safety.action_high in every dimension",
        )
        check(
            all(lo < hi for lo, hi in zip(self.box_low_m, self.box_high_m)),
            "safety.box_low_m must be below safety.box_high_m",
        )
        for name in ("on_out_of_box", "on_too_low", "on_rz_gap", "on_too_fast"):
            check(
                getattr(self, name) in MODES,
                f"safety.{name} must be one of {MODES}, got {getattr(self, name)!r}",
            )
        for name in (
            "max_linear_speed_m_s",
            "max_angular_speed_deg_s",
            "max_gripper_speed_m_s",
            "max_force_n",
        ):
            check(getattr(self, name) > 0, f"safety.{name} must be > 0, got {getattr(self, name)}")
        check(self.tip_m >= 0, f"safety.tip_m must be >= 0 m, got {self.tip_m}")


@dataclass
class FrankaConfig:
    """The Franka link (franky-control over libfranka).

    hostname: the robot's FCI address.
    tcp_from_ee_m: offset (x, y, z) [m] from the end-effector frame configured in Desk to the pad
        centre (the TCP of the actions), in that frame; sent as franky's ``ee_frame`` with every move.
    relative_dynamics_factor: global scale (0, 1] of franky's velocity / acceleration / jerk limits;
        every move is also capped by ``safety.max_linear_speed_m_s``.
    collision_torque_nm / collision_force_n: libfranka collision thresholds (a hit stops the arm).
    realtime: require a real-time kernel (libfranka's default); false only for testing.
    """

    hostname: str = "172.16.0.2"
    tcp_from_ee_m: tuple = (0.0, 0.0, 0.0)
    relative_dynamics_factor: float = 0.15
    collision_torque_nm: float = 20.0
    collision_force_n: float = 30.0
    realtime: bool = True

    def __post_init__(self):
        self.tcp_from_ee_m = tuple(float(v) for v in self.tcp_from_ee_m)
        check(len(self.tcp_from_ee_m) == 3, "franka.tcp_from_ee_m needs x, y, z [m]")
        check(
            0 < self.relative_dynamics_factor <= 1,
            f"franka.relative_dynamics_factor must be in (0, 1], got {self.relative_dynamics_factor}",
        )
        check(
            self.collision_torque_nm > 0 and self.collision_force_n > 0,
            "franka collision thresholds must be > 0",
        )


@dataclass
class RobotConfig:
    """backend: "sim" or "franka"; the primitive, the safety limits and the Franka link."""

    backend: str = "franka"
    primitive: PrimitiveConfig = field(default_factory=PrimitiveConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    franka: FrankaConfig = field(default_factory=FrankaConfig)

    def __post_init__(self):
        check(self.backend in BACKENDS, f"robot backend must be one of {BACKENDS}, got {self.backend!r}")
        check(
            self.primitive.force_n <= self.safety.max_force_n,
            f"primitive.force_n {self.primitive.force_n} N exceeds "
            f"safety.max_force_n {self.safety.max_force_n} N",
        )


def load_robot_config(source: str | None = None, overrides: list[str] | None = None) -> RobotConfig:
    """A preset ("robot-franka", "robot-sim") or YAML path, plus ``key=value`` overrides."""
    return load_config(RobotConfig, source, overrides)
