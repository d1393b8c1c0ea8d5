"""The Franka backend's command construction, against franky's own types (no robot needed)."""

import numpy as np
import pytest

from pinchbot.frames import tool_rotation
from pinchbot.robot.config import load_robot_config
from pinchbot.robot.franka import arm_motion, gripper_command, velocity_factor
from pinchbot.robot.primitive import observation_pose
from pinchbot.robot.safety import check_action

try:
    import franky
except ImportError:  # the command-construction tests need the library's own types
    franky = None
needs_franky = pytest.mark.skipif(
    franky is None, reason="franky-control is not installed ('pinchbot[franka]')"
)

CFG = load_robot_config("robot-franka", ["franka.tcp_from_ee_m=[0.0, 0.0, 0.021]"])
ACTION = [0.600, -0.040, 0.125, 35.0, 8.0, -110.0, 0.009, -1.0]


@pytest.fixture(scope="module")
def plan():
    if franky is None:
        pytest.skip("franky-control is not installed")
    d = check_action(ACTION, CFG, observation_pose(CFG.primitive))
    assert d.ok
    return d.waypoints


@needs_franky
def test_arm_segments_become_absolute_cartesian_waypoint_motions_with_the_planned_pose(plan):
    arms = [w for w in plan if w.kind == "arm"]
    f = velocity_factor(CFG, 1.7, 2.5)
    for w in arms:
        m = arm_motion(w, CFG)
        assert isinstance(m, franky.CartesianWaypointMotion) and len(m.waypoints) == 1
        wp = m.waypoints[0]
        assert wp.reference_type == franky.ReferenceType.Absolute
        pose = np.asarray(wp.target.pose.end_effector_pose.matrix)
        np.testing.assert_allclose(pose[:3, 3], w.position_m, atol=1e-12)
        np.testing.assert_allclose(pose[:3, :3], tool_rotation(*w.euler_deg), atol=1e-9)
        assert wp.minimum_time.to_msec() == round(1000 * w.duration_s)
        assert wp.relative_dynamics_factor.velocity == pytest.approx(f)
        np.testing.assert_allclose(np.asarray(m.ee_frame.translation), [0.0, 0.0, 0.021])
    approach = next(w for w in arms if w.phase == "approach")
    np.testing.assert_allclose(approach.position_m, ACTION[:3])


@needs_franky
def test_the_speed_cap_is_franky_s_relative_velocity_factor():
    # 0.25 m/s of 1.7 m/s binds before 120 deg/s of 2.5 rad/s
    assert velocity_factor(CFG, 1.7, 2.5) == pytest.approx(0.25 / 1.7)
    slow = load_robot_config("robot-franka", ["safety.max_angular_speed_deg_s=10"])
    assert velocity_factor(slow, 1.7, 2.5) == pytest.approx(np.deg2rad(10) / 2.5)


@needs_franky
def test_the_close_is_a_force_limited_grasp_and_the_release_a_move(plan):
    grippers = [w for w in plan if w.kind == "gripper"]
    close = next(w for w in grippers if w.phase == "close")
    cmd = gripper_command(close, CFG, from_gap_m=0.04)
    assert cmd.method == "grasp"
    assert cmd.kwargs["width"] == pytest.approx(0.009) and cmd.kwargs["force"] == 60.0
    assert cmd.kwargs["speed"] == pytest.approx(0.02)
    release = gripper_command(next(w for w in grippers if w.phase == "release"), CFG, from_gap_m=0.009)
    assert release.method == "move" and release.kwargs == {"width": 0.04, "speed": pytest.approx(0.05)}
    # the keyword names are those of franky's own Gripper methods
    for c in (cmd, release):
        for method in (c.method, f"{c.method}_async"):  # the backend sends the asynchronous one
            signature = getattr(franky.Gripper, method).__doc__.splitlines()[0]
            assert all(f"{name}:" in signature for name in c.kwargs), signature


def test_franky_is_named_when_missing(monkeypatch):
    import builtins

    from pinchbot.robot import franka

    real = builtins.__import__

    def no_franky(name, *args, **kwargs):
        if name == "franky":
            raise ImportError("No module named 'franky'")
        return real(name, *args, **kwargs)

    monkeypatch.setattr(builtins, "__import__", no_franky)
    with pytest.raises(ImportError, match=r"pinchbot\[franka\]"):
        franka.import_franky()


def test_the_cli_names_what_a_franka_run_needs(tmp_path, capsys):
    from pinchbot.cli import main

    args = [
        "run",
        "--robot",
        "franka",
        "--policy",
        str(tmp_path),
        "--goal",
        "10",
        "--out",
        str(tmp_path / "o"),
    ]
    assert main(args) == 2
    assert "--rig RIG.yaml" in capsys.readouterr().err
    assert main(["record", "--robot", "franka", "--hand", "scripted", "--out", str(tmp_path / "d.zarr")]) == 2
    assert "person guides the arm" in capsys.readouterr().err
