"""The simulator behind the robot interface, and a dry-run wrapper that moves nothing.

:class:`SimRobot` runs a checked waypoint sequence on a :class:`~pinchbot.sim.world.ClayWorld`: arm
segments move a virtual TCP; a closing gripper segment pinches the clay with the pose the TCP is at
and the width it closes to. The world pinches along one fixed path (approach from ``approach_m``
back along the tool axis with the gripper open at ``open_m``, then close), so the robot refuses to
close anywhere else: a primitive that deviated from the simulator's path could not pass silently.

:class:`DryRunRobot` wraps any robot: it records the commanded segments and tracks the pose they
would reach, without calling the wrapped robot's motion at all.
"""

from __future__ import annotations

import numpy as np

from pinchbot.robot.config import RobotConfig
from pinchbot.robot.interface import Robot, RobotError
from pinchbot.robot.primitive import ARM, GRIPPER, Pose, Waypoint, end_pose, intermediate_position_m
from pinchbot.sim.world import ClayWorld, SimConfig


class SimRobot(Robot):
    """The robot interface over the clay simulator (starts at home, gripper open).

    ``hand_stop_m``: where a hand-guided squeeze stops (the simulator has no contact forces, so a
    scripted hand says where the clay would stop the fingers; see :mod:`pinchbot.robot.record`).
    """

    name = "sim"

    def __init__(self, config: RobotConfig, sim_config: SimConfig | None = None, seed: int = 0):
        super().__init__(config)
        self.world = ClayWorld(sim_config, seed=seed)
        g, p = self.world.config.gripper, config.primitive
        if not (np.isclose(g.approach_m, p.approach_m) and np.isclose(g.open_m, p.open_m)):
            raise ValueError(
                f"primitive approach_m / open_m ({p.approach_m}, {p.open_m}) differ from the simulator's "
                f"gripper ({g.approach_m}, {g.open_m}); the simulator can only pinch along its own path"
            )
        self._pose = Pose.of(p.home_position_m, (0.0, 0.0, 0.0), p.open_m)
        self._arm_trail: list[Pose] = [self._pose]
        self._guiding = False
        self._info: dict = {}
        self.hand_stop_m: float | None = None
        self.n_stops = 0

    def state(self) -> Pose:
        return self._pose

    def new_clay(self, height_m: float, seed: int | None = None) -> None:
        self.world.reset(height_m, seed=seed)
        self._info = {}

    def contact_info(self) -> dict:
        return dict(self._info)

    def execute(self, waypoints: list[Waypoint], on_segment=None) -> None:
        if self._guiding:
            raise RobotError("hand guiding is on: switch it off before commanding motion")
        for i, w in enumerate(waypoints):
            if on_segment is not None:
                on_segment(i, w)
            if w.kind == GRIPPER and w.gap_m < self._pose.gap_m - 1e-12:
                self._check_on_approach_path()
                self._squeeze(w.gap_m)
            self._pose = end_pose([w], self._pose)
            if w.kind == ARM:
                self._arm_trail = [*self._arm_trail[-1:], self._pose]

    def stop(self) -> None:
        self.n_stops += 1
        self._guiding = False
        self._pose = Pose.of(self._pose.position_m, self._pose.euler_deg, self.config.primitive.open_m)

    def set_hand_guiding(self, enabled: bool) -> None:
        self._guiding = bool(enabled)

    def guide_to(self, position_m, euler_deg) -> None:
        """A hand moves the TCP (only in hand-guiding mode)."""
        if not self._guiding:
            raise RobotError("the arm can be moved by hand only in hand-guiding mode")
        self._pose = Pose.of(position_m, euler_deg, self._pose.gap_m)
        self._arm_trail = [self._pose]

    def grasp(self, width_m: float, speed_m_s: float, force_n: float) -> float:
        d = max(float(width_m), float(self.hand_stop_m if self.hand_stop_m is not None else width_m))
        self._squeeze(d)
        self._pose = Pose.of(self._pose.position_m, self._pose.euler_deg, d)
        return d

    def snapshot(self) -> dict:
        """The clay and the TCP, to resume a recording in a new process (the rig keeps its clay)."""
        s = self.world.get_state()
        meta = {k: v for k, v in s.items() if k != "occ"}
        # The sampling generator too, so a resumed run observes what an uninterrupted one would.
        meta["rng_state"] = self.world._rng.bit_generator.state
        return {"occ": s["occ"], "meta": meta, "pose": self._pose}

    def restore(self, snap: dict) -> None:
        meta = dict(snap["meta"])
        rng_state = meta.pop("rng_state", None)
        self.world.set_state({"occ": snap["occ"], **meta})
        if rng_state is not None:
            self.world._rng.bit_generator.state = rng_state
        self._pose = snap["pose"]

    def _squeeze(self, d: float) -> None:
        p = self._pose
        self._info = self.world.pinch([*p.position_m, *p.euler_deg, d])

    def _check_on_approach_path(self) -> None:
        """A plan's close must come right after the approach from the intermediate pose, open."""
        if self._guiding:
            return
        p = self.config.primitive
        here = self._pose
        if len(self._arm_trail) < 2:
            raise RobotError("the simulator closes only after approaching the pinch pose")
        before = self._arm_trail[-2]
        action = [*here.position_m, *here.euler_deg, 0.0]
        ok = (
            np.allclose(before.position_m, intermediate_position_m(action, p), atol=1e-9)
            and np.allclose(before.euler_deg, here.euler_deg, atol=1e-9)
            and np.isclose(here.gap_m, p.open_m)
        )
        if not ok:
            raise RobotError("the simulator pinches only from its approach path (intermediate pose, open)")


class DryRunRobot(Robot):
    """Records the commanded segments and moves nothing; ``commanded`` holds them all in order.
    The env observes the clay once (nothing can change it) and keeps that cloud."""

    moves_nothing = True

    def __init__(self, inner: Robot):
        super().__init__(inner.config)
        self.inner = inner
        self.name = f"{inner.name} (dry run)"
        self._pose = inner.state()
        self.commanded: list[Waypoint] = []

    @property
    def world(self):
        """The wrapped simulator's world (observations of a dry run see the untouched clay)."""
        return self.inner.world

    def state(self) -> Pose:
        return self._pose

    def new_clay(self, height_m: float, seed: int | None = None) -> None:
        self.inner.new_clay(height_m, seed)

    def execute(self, waypoints: list[Waypoint], on_segment=None) -> None:
        for i, w in enumerate(waypoints):
            if on_segment is not None:
                on_segment(i, w)
            self.commanded.append(w)
            self._pose = end_pose([w], self._pose)

    def stop(self) -> None:
        pass

    def set_hand_guiding(self, enabled: bool) -> None:
        raise RobotError("a dry run cannot be hand-guided")

    def grasp(self, width_m: float, speed_m_s: float, force_n: float) -> float:
        raise RobotError("a dry run does not grasp")
