"""The robot a command drives (``--robot franka|sim``, optionally through cameras), and the
command-line rules shared by the commands that drive one (``pinchbot run``, ``pinchbot record``)."""

from __future__ import annotations

import functools
import sys
from pathlib import Path

from pinchbot.robot.config import load_robot_config
from pinchbot.robot.franka import FrankaRobot
from pinchbot.robot.interface import RefusedError, RobotError
from pinchbot.robot.sim_backend import DryRunRobot, SimRobot
from pinchbot.robot.sources import PerceptionSource, SimOracleSource
from pinchbot.utils.units import cm_to_m


def build_robot(kind: str, config: str | None, overrides, rig: str | None, dry_run: bool = False):
    """(robot, cloud source) for ``--robot KIND``; the simulator observes itself unless a rig is given."""
    try:
        return _build_robot(kind, config, overrides, rig, dry_run)
    except ImportError as e:  # a missing extra: one sentence naming it
        raise ValueError(str(e)) from None


def _build_robot(kind, config, overrides, rig, dry_run):
    cfg = load_robot_config(config or f"robot-{kind}", overrides)
    if cfg.backend != kind:
        raise ValueError(
            f"--robot {kind} with a {cfg.backend!r} config ({config}); use robot-{kind} or a matching YAML"
        )
    if rig is not None and not Path(rig).exists():
        raise FileNotFoundError(f"--rig {rig}: no such rig file")
    if kind == "franka" and rig is None:
        raise ValueError("--robot franka needs --rig RIG.yaml (the cameras that observe the clay)")
    # The cameras first: a missing extra or a bad rig file fails before the robot is connected.
    source = PerceptionSource(rig, simulated=kind == "sim") if rig else SimOracleSource()
    if kind == "sim":
        robot = SimRobot(cfg)
    else:
        robot = FrankaRobot(cfg)
    if dry_run:
        robot = DryRunRobot(robot)
    return robot, source


def height_m(args) -> float:
    """``--height-cm`` in metres; a value below 1 looks like metres and is refused."""
    return cm_to_m([args.height_cm], "--height-cm")[0]


def robot_errors(fn):
    """A robot error (reflex, lost connection) ends the command with one line and exit code 1; the
    robot was already stopped and the journal holds every executed pinch. A motion the safety limits
    refuse (the settings' fault, nothing moved) is exit code 2 and says to fix the settings."""

    @functools.wraps(fn)
    def wrapped(args) -> int:
        try:
            return fn(args)
        except RefusedError as e:
            print(
                f"pinchbot {args.command}: error: {e}; nothing moved: fix the robot config "
                "(--config, KEY=VALUE overrides)",
                file=sys.stderr,
            )
            return 2
        except RobotError as e:
            print(
                f"pinchbot {args.command}: robot error: {e}; run the same command to resume", file=sys.stderr
            )
            return 1

    return wrapped
