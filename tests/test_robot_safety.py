"""Safety: out-of-box, too-low, Rz-gap, too-fast and NaN actions are refused or clipped before anything
moves, and the refusal is in the episode record."""

import json

import numpy as np
import pytest

from pinchbot.control.projection import ProjectionConfig
from pinchbot.control.rollout import ReplayPolicy, RolloutConfig
from pinchbot.eval import eval_dir
from pinchbot.frames import STAGE_TOP_Z_M, tool_rotation
from pinchbot.robot.config import load_robot_config
from pinchbot.robot.env import RealPinchEnv
from pinchbot.robot.primitive import observation_pose
from pinchbot.robot.run import EpisodeSpec, run_on_robot
from pinchbot.robot.safety import check_action
from pinchbot.robot.sim_backend import SimRobot
from pinchbot.robot.sources import SimOracleSource
from pinchbot.sim.world import ClayWorld

GOOD = [0.655, 0.012, 0.118, 2.0, -1.5, 95.0, 0.012, -1.0]


def _cfg(*overrides):
    return load_robot_config("robot-franka", list(overrides))


def _check(action, *overrides):
    cfg = _cfg(*overrides)
    return check_action(action, cfg, observation_pose(cfg.primitive))


def _with(**changes):
    a = list(GOOD)
    names = ["x", "y", "z", "rx", "ry", "rz", "d", "gamma"]
    for k, v in changes.items():
        a[names.index(k)] = v
    return a


def test_a_good_action_passes_unchanged():
    d = _check(GOOD)
    assert d.ok and not d.clipped and d.action == GOOD


def test_an_out_of_box_action_is_clipped_into_the_workspace_or_refused():
    d = _check(_with(x=0.90, d=0.06))
    assert d.ok and d.action[0] == 0.80 and d.action[6] == 0.04
    assert any("x_m" in n for n in d.clipped) and any("d_m" in n for n in d.clipped)
    d = _check(_with(x=0.90), "safety.on_out_of_box=refuse")
    assert not d.ok and d.action is None and d.waypoints is None and "x_m" in d.refused[0]


def test_a_pinch_too_close_to_the_stage_is_refused_or_raised():
    low = STAGE_TOP_Z_M + 0.006
    d = _check(_with(z=low))
    assert not d.ok and "too low" in d.refused[0]
    d = _check(_with(z=low), "safety.on_too_low=clip")
    tip_z = d.action[2] + 0.012 * tool_rotation(*d.action[3:6])[2, 2]
    assert d.ok and d.action[2] - STAGE_TOP_Z_M >= 0.012 and tip_z - STAGE_TOP_Z_M == pytest.approx(0.002)
    # the fingertips reach tip_m below the TCP: their limit can bind first
    d = _check(_with(z=STAGE_TOP_Z_M + 0.0135, rx=0.0, ry=0.0), "safety.on_too_low=clip")
    assert d.ok and d.action[2] == pytest.approx(STAGE_TOP_Z_M + 0.014)


def test_an_rz_in_the_wrist_gap_is_clipped_to_the_nearest_edge_or_refused():
    assert _check(_with(rz=215.0)).action[5] == 207.0
    assert _check(_with(rz=238.0)).action[5] == -117.0
    assert _check(_with(rz=300.0)).action[5] == pytest.approx(-60.0)  # a wrap, the same pose
    assert not _check(_with(rz=300.0)).clipped
    d = _check(_with(rz=215.0), "safety.on_rz_gap=refuse")
    assert not d.ok and "gap" in d.refused[0]


def test_a_too_fast_move_is_slowed_to_the_limit_or_refused():
    d = _check(GOOD, "primitive.travel_s=0.2")
    travel = next(w for w in d.waypoints if w.phase == "travel")
    obs = np.array(_cfg().primitive.observation_position_m)
    dist = np.linalg.norm(np.array(travel.position_m) - obs)
    assert d.ok and travel.duration_s == pytest.approx(dist / 0.25)
    assert any("travel too fast" in n for n in d.clipped)
    d = _check(GOOD, "primitive.travel_s=0.2", "safety.on_too_fast=refuse")
    assert not d.ok and "too fast" in d.refused[0]


def test_nan_and_inf_actions_are_always_refused():
    for bad in (np.nan, np.inf):
        d = _check(_with(y=bad), "safety.on_out_of_box=clip")
        assert not d.ok and "NaN or inf" in d.refused[0] and "y_m" in d.refused[0]
        assert d.to_dict()["requested"][1] is None  # JSON-able


def test_a_waypoint_outside_the_safety_box_is_refused_never_clipped():
    d = _check(GOOD, "safety.box_high_m=[0.85, 0.25, 0.30]")  # the observation pose is at z 0.325
    assert not d.ok and "outside the safety box" in " ".join(d.refused)


def test_a_force_above_the_limit_is_rejected_at_load():
    with pytest.raises(ValueError, match="max_force_n"):
        _cfg("primitive.force_n=80")


def _robot():
    return SimRobot(_cfg())  # the rig's limits on the simulator


def test_a_refused_step_moves_nothing_and_ends_the_episode():
    robot = _robot()
    env = RealPinchEnv(robot, SimOracleSource())
    obs, _ = env.reset(seed=3, options={"height_m": 0.06})
    occ, pose = robot.world.occ.copy(), robot.state()
    obs2, _, terminated, truncated, info = env.step(_with(z=STAGE_TOP_Z_M + 0.005))
    assert truncated and not terminated and "too low" in info["refused"][0]
    assert robot.world.n_pinches == 0 and np.array_equal(robot.world.occ, occ) and robot.state() == pose
    np.testing.assert_array_equal(obs2["point_cloud"], obs["point_cloud"])
    assert env.observation_space.contains(obs2)  # PinchPot-v0's spaces
    np.testing.assert_array_equal(obs2["agent_pos"], obs["agent_pos"])


def _spec():
    world = ClayWorld()
    world.reset(0.07, seed=9)  # another cylinder as the goal: any cloud will do here
    return EpisodeSpec("ep", world.sample_surface(2048), 0.06, env_seed=3, policy_seed=3)


def test_a_refusal_is_in_the_episode_record(tmp_path):
    robot = _robot()
    policy = ReplayPolicy([GOOD, _with(z=STAGE_TOP_Z_M + 0.005), GOOD, _with(gamma=1.0)])
    cfg = RolloutConfig(projection=ProjectionConfig(enabled=False))
    rec = run_on_robot(robot, SimOracleSource(), policy, _spec(), tmp_path, eval_dir, cfg)
    assert rec["n_actions"] == 1 == robot.world.n_pinches and rec["stop_reason"] == "refused"
    assert rec["refused"] == [{"step": 1, "reasons": rec["pinches"][1]["safety"]["refused"]}]
    assert "too low" in rec["refused"][0]["reasons"][0]
    on_disk = json.loads((tmp_path / "episodes" / "ep.json").read_text())
    assert on_disk["refused"] == rec["refused"] and on_disk["pinches"][1]["status"] == "refused"
    with np.load(tmp_path / "episodes" / "ep.npz") as z:
        assert z["clouds"].shape == (2, 2048, 3)  # the refused step added no state


def test_a_nan_from_the_policy_is_refused_and_recorded_before_anything_moves(tmp_path):
    robot = _robot()
    policy = ReplayPolicy([GOOD, _with(x=np.nan), GOOD])
    cfg = RolloutConfig(projection=ProjectionConfig(enabled=False))
    with pytest.raises(ValueError, match="non-finite"):
        run_on_robot(robot, SimOracleSource(), policy, _spec(), tmp_path, eval_dir, cfg)
    assert robot.world.n_pinches == 1
    partial = json.loads((tmp_path / "episodes" / "ep.partial.json").read_text())
    assert partial["complete"] is False and partial["n_actions"] == 1
    assert "NaN" in partial["refused"][0]["reasons"][0] and partial["refused"][0]["step"] == 1
