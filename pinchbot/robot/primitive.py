"""The pinch primitive: an action -> the robot's waypoint sequence (what a dry run prints).

The reference's sequence is in docs/conventions.md [pinch]; here it is, segment by segment.

From the observation pose (wrist camera over the bowl, tool straight down at
``observation_rz_deg``), one pinch of action ``[x, y, z, Rx, Ry, Rz, d]`` is:

1. ``open``: gripper to ``open_m`` (4 cm);
2. ``rotate``: wrist turns to Rz in steps of at most ``wrist_step_max_deg`` (100 deg), linear in Rz
   inside the window: from Rz 0 every target below -100 deg gets an intermediate Rz (the reference's
   rule; its intermediate value is not known here, the step midpoint is used), and so does every
   target above 100 deg (a Cartesian orientation move takes the shortest rotation, which beyond 180
   deg would turn the wrong way, through the wrist's gap);
3. ``travel``: to the intermediate pose, ``approach_m`` (5.5 cm) back along the tool's approach axis,
   full orientation;
4. ``approach``: along the approach axis to the pinch pose, gripper open;
5. ``close``: gripper closes to d with the force limit (60 N);
6. ``wait``; 7. ``release``: open to ``open_m``; 8. ``retract``: back to the intermediate pose;
9. ``lift``: to the observation position, tool straight down at Rz;
10. ``unrotate``: wrist back to ``observation_rz_deg``, in steps as in 2.

Phases 3-5 are the simulator's pinch path (``ClayWorld.pinch``: approach from ``approach_m`` back
with the gripper open at ``open_m``, close to d at the pose); the tests compare them pose by pose.
Every duration, speed and force comes from :class:`~pinchbot.robot.config.PrimitiveConfig`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from pinchbot.frames import tool_rotation
from pinchbot.robot.config import PrimitiveConfig

ARM, GRIPPER, WAIT = "arm", "gripper", "wait"


@dataclass(frozen=True)
class Waypoint:
    """One commanded segment; its targets are reached at its end.

    phase: the primitive's phase name (see the module doc).
    kind: "arm" (move the TCP to ``position_m`` / ``euler_deg``), "gripper" (change the width to
        ``gap_m``; with ``force_n`` a force-limited grasp) or "wait" (hold still).
    position_m: TCP target (3,) [m], base frame; for gripper / wait segments where the TCP is.
    euler_deg: tool orientation (3,) ``[Rx, Ry, Rz]`` [deg] (``pinchbot.frames`` convention).
    gap_m: gripper width at the end of the segment [m].
    duration_s: arm: the move's minimum time; gripper: width change / speed; wait: the dwell.
    force_n: grasp force limit [N] of a closing gripper segment, else None.
    """

    phase: str
    kind: str
    position_m: tuple
    euler_deg: tuple
    gap_m: float
    duration_s: float
    force_n: float | None = None

    @property
    def rotation(self) -> np.ndarray:
        """World-from-tool rotation (3, 3) of the target."""
        return tool_rotation(*self.euler_deg)

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class Pose:
    """Where the robot is: TCP position (3,) [m], Euler angles (3,) [deg], gripper width [m]."""

    position_m: tuple
    euler_deg: tuple
    gap_m: float

    @classmethod
    def of(cls, position_m, euler_deg, gap_m) -> Pose:
        return cls(tuple(float(v) for v in position_m), tuple(float(v) for v in euler_deg), float(gap_m))


def observation_pose(cfg: PrimitiveConfig) -> Pose:
    return Pose.of(cfg.observation_position_m, (0.0, 0.0, cfg.observation_rz_deg), cfg.open_m)


def wrist_steps(rz_from_deg: float, rz_to_deg: float, step_max_deg: float) -> list[float]:
    """Rz values [deg] after each wrist step from ``rz_from_deg`` to ``rz_to_deg`` (both in the
    window), linear in Rz so the wrist never crosses the gap; empty when already there."""
    delta = float(rz_to_deg) - float(rz_from_deg)
    if abs(delta) < 1e-9:
        return []
    n = int(np.ceil(abs(delta) / step_max_deg - 1e-12))
    return [float(rz_from_deg + delta * k / n) for k in range(1, n + 1)]


def intermediate_position_m(action, cfg: PrimitiveConfig) -> np.ndarray:
    """TCP (3,) [m] ``approach_m`` back along the approach axis from the action's pose."""
    a = np.asarray(action, dtype=np.float64)
    return a[:3] - cfg.approach_m * tool_rotation(a[3], a[4], a[5])[:, 2]


def plan_pinch(action, cfg: PrimitiveConfig, start: Pose) -> list[Waypoint]:
    """Waypoints of one pinch of ``action`` (7,) or (8,) [m, deg] (already checked: finite, Rz in the
    window), from the robot's current pose ``start`` (normally the observation pose)."""
    a = np.asarray(action, dtype=np.float64)[:7]
    pos, euler, d = tuple(a[:3]), tuple(a[3:6]), float(a[6])
    inter = tuple(intermediate_position_m(a, cfg))
    obs = observation_pose(cfg)
    wps: list[Waypoint] = []
    here, rz_here = start.position_m, start.euler_deg[2]
    if start.gap_m != cfg.open_m:
        wps.append(_gripper("open", here, start.euler_deg, cfg.open_m, start.gap_m, cfg.open_speed_m_s))
    if not np.allclose(start.euler_deg[:2], 0.0):
        # Tilted (e.g. after an interrupted pinch): straighten up first, keeping the position.
        wps.append(Waypoint("rotate", ARM, here, (0.0, 0.0, rz_here), cfg.open_m, cfg.rotate_s))
    for rz in wrist_steps(rz_here, euler[2], cfg.wrist_step_max_deg):
        wps.append(Waypoint("rotate", ARM, here, (0.0, 0.0, rz), cfg.open_m, cfg.rotate_s))
    wps.append(Waypoint("travel", ARM, inter, euler, cfg.open_m, cfg.travel_s))
    wps.append(Waypoint("approach", ARM, pos, euler, cfg.open_m, cfg.approach_s))
    wps.append(_gripper("close", pos, euler, d, cfg.open_m, cfg.close_speed_m_s, cfg.force_n))
    return wps + plan_release(a, cfg, obs, closed_gap_m=d)


def plan_release(action, cfg: PrimitiveConfig, end: Pose | None = None, closed_gap_m=None) -> list[Waypoint]:
    """The tail of a pinch (also of a taught one): wait, open, retract, lift, unrotate to ``end``."""
    a = np.asarray(action, dtype=np.float64)[:7]
    pos, euler = tuple(a[:3]), tuple(a[3:6])
    end = end or observation_pose(cfg)
    d = float(a[6] if closed_gap_m is None else closed_gap_m)
    inter = tuple(intermediate_position_m(a, cfg))
    wps = [
        Waypoint("wait", WAIT, pos, euler, d, cfg.wait_s),
        _gripper("release", pos, euler, cfg.open_m, d, cfg.open_speed_m_s),
        Waypoint("retract", ARM, inter, euler, cfg.open_m, cfg.retract_s),
        Waypoint("lift", ARM, end.position_m, (0.0, 0.0, euler[2]), cfg.open_m, cfg.travel_s),
    ]
    for rz in wrist_steps(euler[2], end.euler_deg[2], cfg.wrist_step_max_deg):
        wps.append(Waypoint("unrotate", ARM, end.position_m, (0.0, 0.0, rz), cfg.open_m, cfg.rotate_s))
    return wps


def plan_move(phase: str, target: Pose, cfg: PrimitiveConfig, start: Pose) -> list[Waypoint]:
    """Go to ``target`` (home or observation): open, straighten up, lift to the target's height,
    turn the wrist in steps, then move across."""
    wps: list[Waypoint] = []
    here = start.position_m
    if start.gap_m != cfg.open_m:
        wps.append(_gripper("open", here, start.euler_deg, cfg.open_m, start.gap_m, cfg.open_speed_m_s))
    rz = start.euler_deg[2]
    if not np.allclose(start.euler_deg[:2], 0.0) or here[2] < target.position_m[2] - 1e-9:
        here = (here[0], here[1], max(here[2], target.position_m[2]))
        wps.append(Waypoint(phase, ARM, here, (0.0, 0.0, rz), cfg.open_m, cfg.home_s))
    for r in wrist_steps(rz, target.euler_deg[2], cfg.wrist_step_max_deg):
        wps.append(Waypoint(phase, ARM, here, (0.0, 0.0, r), cfg.open_m, cfg.rotate_s))
    wps.append(Waypoint(phase, ARM, target.position_m, target.euler_deg, cfg.open_m, cfg.home_s))
    return wps


def end_pose(waypoints, start: Pose) -> Pose:
    """The pose after executing ``waypoints`` from ``start``."""
    pose = start
    for w in waypoints:
        if w.kind == ARM:
            pose = Pose.of(w.position_m, w.euler_deg, pose.gap_m)
        elif w.kind == GRIPPER:
            pose = replace(pose, gap_m=float(w.gap_m))
    return pose


def _gripper(phase, pos, euler, gap, from_gap, speed, force=None) -> Waypoint:
    return Waypoint(phase, GRIPPER, tuple(pos), tuple(euler), float(gap), abs(from_gap - gap) / speed, force)
