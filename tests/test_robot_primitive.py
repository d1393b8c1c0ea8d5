"""The pinch primitive: the dry-run pose sequence is the simulator's pinch path; the wrist's Rz steps."""

import numpy as np
import pytest

from pinchbot.frames import RZ_WINDOW_DEG, STAGE_TOP_Z_M, in_rz_gap, tool_rotation
from pinchbot.robot.config import load_robot_config
from pinchbot.robot.interface import RobotError
from pinchbot.robot.primitive import observation_pose, wrist_steps
from pinchbot.robot.sim_backend import DryRunRobot, SimRobot
from pinchbot.sim.world import ClayWorld

CFG = load_robot_config("robot-sim")
ACTIONS = [
    [0.655, 0.012, 0.118, 2.0, -1.5, 95.0, 0.012, -1.0],  # upright, on the wall
    [0.600, -0.040, 0.125, 35.0, 8.0, -110.0, 0.009, -1.0],  # flared, Rz past the intermediate
    [0.700, 0.030, 0.140, -20.0, -12.0, 200.0, 0.010, -1.0],  # Rz near the window's top edge
    [0.850, 0.050, 0.080, 5.0, 0.0, 300.0, 0.050, 1.0],  # outside the workspace: x, z and d clipped
]


@pytest.fixture
def substeps(monkeypatch):
    """Every finger sub-step the simulator executes: (rotation, TCP [m], gap [m], push directions)."""
    calls = []
    original = ClayWorld._motion  # one call per finger motion (approach, close) with all its sub-steps

    def spy(self, rot, tcps, gaps, lo, hi, dirs, moved, lost):
        for tcp, gap in zip(np.asarray(tcps), np.asarray(gaps)):
            calls.append((np.array(rot), np.array(tcp), float(gap), np.array(dirs)))
        return original(self, rot, tcps, gaps, lo, hi, dirs, moved, lost)

    monkeypatch.setattr(ClayWorld, "_motion", spy)
    return calls


@pytest.mark.parametrize("action", ACTIONS)
def test_the_dry_run_pose_sequence_is_the_simulators_gripper_path(action, substeps):
    dry = DryRunRobot(SimRobot(CFG))
    dry.move_to_observation()
    dry.commanded.clear()
    decision = dry.plan(action)
    dry.pinch(decision)
    phases = {w.phase: w for w in dry.commanded}
    # the simulator's own pinch of the same requested action, clay in place
    world = ClayWorld()
    world.reset(0.06, seed=0)
    info = world.pinch(action)
    np.testing.assert_array_equal(info["executed_action"], decision.action)  # same clipping and wrap
    rot = tool_rotation(*decision.action[3:6])
    approach = [c for c in substeps if np.allclose(c[3][0], c[3][1])]
    close = [c for c in substeps if np.allclose(c[3][0], -c[3][1])]
    assert len(approach) + len(close) == len(substeps) and approach and close
    start, pose = np.array(phases["travel"].position_m), np.array(phases["approach"].position_m)
    n = len(approach)
    for s, (r, tcp, gap, _) in enumerate(approach, start=1):
        np.testing.assert_allclose(tcp, start + s / n * (pose - start), atol=1e-12)
        np.testing.assert_allclose(r, phases["travel"].rotation, atol=1e-12)
        assert gap == phases["travel"].gap_m == phases["approach"].gap_m == 0.04
    np.testing.assert_allclose(rot, phases["approach"].rotation, atol=1e-12)
    for r, tcp, _, _ in close:
        np.testing.assert_allclose(tcp, phases["close"].position_m, atol=1e-12)
        np.testing.assert_allclose(r, phases["close"].rotation, atol=1e-12)
    gaps = [c[2] for c in close]
    assert gaps == sorted(gaps, reverse=True) and gaps[-1] == pytest.approx(phases["close"].gap_m, abs=1e-12)
    assert phases["close"].force_n == 60.0
    # open and retract return along the same line the simulator approached on
    assert phases["release"].gap_m == 0.04
    np.testing.assert_allclose(phases["retract"].position_m, start, atol=1e-12)
    np.testing.assert_allclose(dry.state().position_m, observation_pose(CFG.primitive).position_m)
    assert dry.state().euler_deg == (0.0, 0.0, 0.0)


def test_a_dry_run_moves_nothing():
    sim = SimRobot(CFG)
    sim.new_clay(0.06, seed=0)
    before = sim.world.occ.copy()
    dry = DryRunRobot(sim)
    dry.pinch(dry.plan(ACTIONS[0]))
    assert sim.world.n_pinches == 0 and np.array_equal(sim.world.occ, before)
    assert sim.state() != dry.state() and len(dry.commanded) > 5


def test_the_simulator_refuses_to_close_off_its_approach_path():
    sim = SimRobot(CFG)
    sim.new_clay(0.06, seed=0)
    sim.move_to_observation()
    wps = [w for w in sim.plan(ACTIONS[0]).waypoints if w.phase != "travel"]
    with pytest.raises(RobotError, match="approach path"):
        sim.execute(wps)
    assert sim.world.n_pinches == 0


def test_the_wrist_turns_in_steps_inside_the_window_with_an_intermediate_below_minus_100_deg():
    step = CFG.primitive.wrist_step_max_deg
    for target in np.linspace(RZ_WINDOW_DEG[0], RZ_WINDOW_DEG[1], 41):
        steps = wrist_steps(0.0, target, step)
        path = [0.0, *steps]
        assert steps[-1] == pytest.approx(target) if abs(target) > 1e-9 else steps == []
        assert all(abs(b - a) <= step + 1e-9 for a, b in zip(path, path[1:]))
        assert not any(in_rz_gap(r) for r in path) and min(path) >= RZ_WINDOW_DEG[0]
        if target < -100.0:
            assert len(steps) >= 2  # an intermediate Rz first
        elif abs(target) <= 100.0:
            assert len(steps) <= 1


def test_every_rotate_segment_of_a_pinch_turns_less_than_180_degrees():
    dry = DryRunRobot(SimRobot(CFG))
    dry.move_to_observation()
    for rz in (-117.0, -101.0, 150.0, 207.0):
        dry.commanded.clear()
        dry.pinch(dry.plan([0.63, 0.0, STAGE_TOP_Z_M + 0.025, 0.0, 0.0, rz, 0.01, -1.0]))
        turns = [w.euler_deg[2] for w in dry.commanded if w.phase in ("rotate", "unrotate")]
        path = [0.0, *turns]
        assert max(abs(b - a) for a, b in zip(path, path[1:])) <= 100.0 + 1e-9
        assert turns[-1] == 0.0


def test_a_pose_read_back_from_its_rotation_gives_the_actions_euler_angles():
    from pinchbot.frames import tool_euler_deg

    rng = np.random.default_rng(0)
    for _ in range(200):
        euler = [rng.uniform(-60, 60), rng.uniform(-30, 30), rng.uniform(*RZ_WINDOW_DEG)]
        np.testing.assert_allclose(tool_euler_deg(tool_rotation(*euler)), euler, atol=1e-9)
    # an Rz outside the window reads back wrapped into it: the same pose
    np.testing.assert_allclose(tool_euler_deg(tool_rotation(0.0, 0.0, 300.0)), [0.0, 0.0, -60.0], atol=1e-9)
