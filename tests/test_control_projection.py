"""Collision projection (paper Sec. IV-E) and test-time sub-goals."""

import numpy as np
import pytest

from pinchbot.config import ConfigError
from pinchbot.control.projection import ProjectionConfig, pinch_point_xy, project_action
from pinchbot.control.subgoals import SubgoalSchedule, subgoal_indices
from pinchbot.metrics import bowl_axis_xy, bowl_radius


def ring_cloud(radius_m=0.04, centre=(0.63, -0.005), n=2048, seed=0):
    """A ring wall (3 mm thick) of the given outer radius: a bowl seen from above."""
    rng = np.random.default_rng(seed)
    a = rng.uniform(0, 2 * np.pi, n)
    r = radius_m - rng.uniform(0, 0.003, n)
    z = rng.uniform(0.095, 0.13, n)
    return np.stack([centre[0] + r * np.cos(a), centre[1] + r * np.sin(a), z], axis=1)


def action_at(x, y, rx=0.0, ry=0.0):
    return np.array([x, y, 0.11, rx, ry, 75.0, 0.011, -1.0])


def test_projection_moves_an_inside_action_radially_onto_the_circle():
    cloud = ring_cloud()
    cfg = ProjectionConfig(margin_m=0.005, start_step=2, reference="tcp")
    axis, radius = bowl_axis_xy(cloud), bowl_radius(cloud, 0.95)
    raw = action_at(axis[0] + 0.01, axis[1] + 0.005)
    res = project_action(raw, cloud, step=5, cfg=cfg)
    assert res.fired
    moved = res.action[:2] - axis
    # onto the circle of radius - margin ...
    assert np.linalg.norm(moved) == pytest.approx(radius - cfg.margin_m, abs=1e-9)
    # ... along the same ray from the axis
    before = raw[:2] - axis
    assert before[0] * moved[1] - before[1] * moved[0] == pytest.approx(0.0, abs=1e-12)
    assert np.dot(before, moved) > 0


def test_projection_keeps_z_rotations_d_and_gamma():
    cloud = ring_cloud()
    raw = action_at(0.632, -0.004, rx=20.0, ry=-4.0)
    raw[7] = 1.0
    res = project_action(raw, cloud, step=3)
    assert res.fired
    np.testing.assert_array_equal(res.action[2:], raw[2:])


def test_projection_leaves_an_outside_action_unchanged():
    cloud = ring_cloud()
    axis, radius = bowl_axis_xy(cloud), bowl_radius(cloud)
    raw = action_at(axis[0] + radius - 0.010, axis[1])  # within the margin band: outside radius - 15 mm
    res = project_action(raw, cloud, step=10)
    assert not res.fired
    np.testing.assert_array_equal(res.action, raw)
    far = action_at(axis[0], axis[1] + radius + 0.01)
    assert not project_action(far, cloud, step=10).fired


def test_projection_never_fires_before_its_start_step():
    cloud = ring_cloud()
    raw = action_at(*bowl_axis_xy(cloud))
    cfg = ProjectionConfig(start_step=4)
    for step in range(4):
        res = project_action(raw, cloud, step=step, cfg=cfg)
        assert not res.fired
        np.testing.assert_array_equal(res.action, raw)
    assert project_action(raw, cloud, step=4, cfg=cfg).fired


def test_projection_off_returns_the_raw_action():
    cloud = ring_cloud()
    raw = action_at(*bowl_axis_xy(cloud))
    res = project_action(raw, cloud, step=50, cfg=ProjectionConfig(enabled=False))
    assert not res.fired
    np.testing.assert_array_equal(res.action, raw)


def test_an_action_on_the_axis_is_moved_along_the_closing_direction():
    cloud = ring_cloud()
    axis = bowl_axis_xy(cloud)
    res = project_action(action_at(*axis), cloud, step=5)
    assert res.fired
    assert np.linalg.norm(res.action[:2] - axis) == pytest.approx(bowl_radius(cloud) - 0.015, abs=1e-9)


def test_a_tilted_pinch_is_judged_where_the_tool_axis_meets_the_rim():
    cloud = ring_cloud()
    axis, radius = bowl_axis_xy(cloud), bowl_radius(cloud)
    # Upright tool: the rim crossing is the TCP itself, so "rim" and "tcp" agree.
    up = action_at(axis[0] + 0.01, axis[1])
    np.testing.assert_allclose(pinch_point_xy(up, cloud), up[:2])
    np.testing.assert_allclose(
        project_action(up, cloud, 5).action,
        project_action(up, cloud, 5, ProjectionConfig(reference="tcp")).action,
    )
    # Tilted tool: the TCP is low and inside; the rim crossing is what lands on the circle.
    tilted = action_at(axis[0] + 0.005, axis[1] + 0.002, rx=25.0, ry=5.0)
    res = project_action(tilted, cloud, step=5)
    assert res.fired
    moved = pinch_point_xy(res.action, cloud)
    assert np.linalg.norm(moved - axis) == pytest.approx(radius - 0.015, abs=1e-9)
    np.testing.assert_array_equal(res.action[2:], tilted[2:])


def test_projection_rejects_bad_config_and_actions_by_name():
    with pytest.raises(ConfigError, match="margin_m"):
        ProjectionConfig(margin_m=-0.001)
    with pytest.raises(ConfigError, match="fraction"):
        ProjectionConfig(fraction=1.5)
    with pytest.raises(ConfigError, match="start_step"):
        ProjectionConfig(start_step=-1)
    with pytest.raises(ConfigError, match="reference"):
        ProjectionConfig(reference="flange")
    with pytest.raises(ValueError, match="shape"):
        project_action(np.zeros(5), ring_cloud(), step=3)
    with pytest.raises(ValueError, match="NaN"):
        project_action(np.full(8, np.nan), ring_cloud(), step=3)


def test_subgoals_are_states_n_plus_k_step_clamped_to_the_final_state():
    np.testing.assert_array_equal(subgoal_indices(0, 8, 2, 25), [8, 16])
    np.testing.assert_array_equal(subgoal_indices(5, 8, 2, 25), [13, 21])
    np.testing.assert_array_equal(subgoal_indices(10, 8, 2, 25), [18, 24])
    np.testing.assert_array_equal(subgoal_indices(40, 8, 2, 25), [24, 24])
    clouds = np.arange(25, dtype=np.float32)[:, None, None] * np.ones((25, 4, 3), np.float32)
    sched = SubgoalSchedule(clouds, step=8, count=2)
    sub = sched.at(12)
    assert sub.shape == (2, 4, 3)
    assert sub[0, 0, 0] == 20 and sub[1, 0, 0] == 24
    with pytest.raises(ValueError, match="step"):
        SubgoalSchedule(clouds, step=0, count=2)
