"""The clay world's physical claims (issue: the clay world)."""

import numpy as np
import pytest

from pinchbot.data.augmentation import rotate_actions, rotate_cloud_np
from pinchbot.frames import STAGE_CENTER_XY_M, STAGE_TOP_Z_M
from pinchbot.metrics import chamfer_mm
from pinchbot.sim import clay
from pinchbot.sim.demonstrator import demonstrate
from pinchbot.sim.gripper import ToolPose
from pinchbot.sim.world import ClayWorld, cylinder_radius_m

CX, CY = STAGE_CENTER_XY_M


def wall_world(x0=CX + 0.03, thickness=0.010, height=0.04) -> ClayWorld:
    """A straight wall along y, ``thickness`` thick in x, standing on the stage."""
    w = ClayWorld()
    w.reset(0.06)
    x = w.origin[0] + (np.arange(w.shape[0]) + 0.5) * w.h
    y = w.origin[1] + (np.arange(w.shape[1]) + 0.5) * w.h
    z = (np.arange(w.shape[2]) + 0.5) * w.h
    occ = (
        (x[:, None, None] >= x0)
        & (x[:, None, None] < x0 + thickness)
        & (np.abs(y[None, :, None] - CY) < 0.04)
        & (z[None, None, :] < height)
    )
    state = w.get_state()
    state["occ"] = occ.astype(np.float32)
    w.set_state(state)
    return w


def wall_pinch(x_tcp, d=0.010, rx=0.0, z_above=0.02):
    """A pinch closing along world x (Rz = 90 deg): the convex finger comes from -x."""
    return np.array([x_tcp, CY, STAGE_TOP_Z_M + z_above, rx, 0.0, 90.0, d])


def x_profile(w: ClayWorld):
    """Occupied x-range [m] of the wall in the pad's y band, per height cell."""
    x = w.origin[0] + (np.arange(w.shape[0]) + 0.5) * w.h
    band = w.occ[:, np.abs(w.origin[1] + (np.arange(w.shape[1]) + 0.5) * w.h - CY) < 0.004, :].mean(axis=1)
    return x, band


def random_pinches(rng, n, height=0.06):
    r0 = cylinder_radius_m(height, 150e-6)
    out = []
    for _ in range(n):
        phi = rng.uniform(0, 2 * np.pi)
        r = rng.uniform(0.3, 1.4) * r0
        out.append(
            [
                CX + r * np.cos(phi),
                CY + r * np.sin(phi),
                STAGE_TOP_Z_M + rng.uniform(0.01, 0.05),
                rng.uniform(-10, 40),
                rng.uniform(-10, 10),
                np.rad2deg(phi) + 90 + rng.normal(0, 20),
                rng.uniform(0.006, 0.02),
            ]
        )
    return np.array(out)


def test_volume_is_conserved_over_thirty_random_pinches():
    w = ClayWorld()
    w.reset(0.06)
    v0 = w.volume_m3()
    moved = 0.0
    for a in random_pinches(np.random.default_rng(0), 30):
        moved += w.pinch(a)["moved_volume_m3"]
    assert moved > 0.2 * v0, "the random pinches should actually move clay"
    assert not w.torn
    assert abs(w.volume_m3() - v0) / v0 < 0.01


def test_rotating_scene_and_actions_gives_the_rotated_result():
    """Compared on dense samples (40k points; two samplings of one surface differ by ~0.95 mm CD).

    The voxel grid is not exactly rotation-equivariant: the difference grows slowly with the number
    of pinches (about 1.2-1.4 mm after 3, 1.6-1.8 mm after 8, on demonstrator actions).
    """
    actions = demonstrate(0.06, 0.10, seed=3, n_points=64).actions[:8]
    for angle in (37.0, 23.0, 53.0, 71.0, 127.0):
        rotated = rotate_actions(actions, angle)
        turned = np.remainder(rotated[:, 5] - actions[:, 5] - angle + 180.0, 360.0) - 180.0
        if np.allclose(turned, 0.0, atol=1e-4):  # no Rz of the rotated pinches falls in the wrist's gap
            break
    else:
        pytest.fail("no test angle keeps every rotated Rz executable")
    a, b = ClayWorld(), ClayWorld()
    a.reset(0.06)
    b.reset(0.06)
    for t, (x, y) in enumerate(zip(actions, rotated)):
        a.pinch(x)
        b.pinch(y)
        if t + 1 in (3, 8):
            dense_a = rotate_cloud_np(a.sample_surface(40000, seed=1), angle)
            dense_b = b.sample_surface(40000, seed=2)
            cd = chamfer_mm(dense_a, dense_b)
            bound = 1.5 if t + 1 == 3 else 2.0
            assert cd <= bound, f"after {t + 1} pinches the rotated scene differs by CD {cd:.2f} mm"
            # ... while keeping the actions unrotated (the reference's augmentation bug) is far off.
            assert chamfer_mm(a.sample_surface(40000, seed=1), dense_b) > 2 * cd


def test_a_moving_finger_pushes_the_wall_it_closes_on():
    w = wall_world(x0=CX + 0.02)
    x, before = x_profile(w)
    centre_before = (x[:, None] * before).sum() / before.sum()
    w.pinch(wall_pinch(CX + 0.035, d=0.010))  # wall at 2-3 cm, convex finger closes from 1.5 cm to 3 cm
    _, after = x_profile(w)
    centre_after = (x[:, None] * after).sum() / after.sum()
    assert centre_after - centre_before > 0.004
    # nothing of the wall is left where the finger passed (1.5-2.9 cm), above its tips (0.8 cm)
    swept = (x > CX + 0.016) & (x < CX + 0.028)
    assert after[swept, 4:14].max() < 0.05


def test_no_clay_behind_a_moving_finger_inside_the_fingers_or_below_the_stage():
    w = wall_world()
    a = wall_pinch(CX + 0.035, d=0.008)
    w.pinch(a)
    pose = ToolPose.from_action(a)
    cov = np.zeros(w.shape, np.float32)
    owner = np.full(w.shape, -1, np.int8)
    clay.finger_coverage(
        w.shape,
        cov,
        owner,
        np.zeros(3, np.int64),
        np.array(w.shape, np.int64),
        w.origin,
        w.h,
        pose.rotation,
        pose.position_m,
        0.008,
        w.config.gripper.params(),
    )
    assert (w.occ + cov).max() <= 1.0 + 1e-4, "clay left inside the fingers' final volumes"
    cloud = w.sample_surface(20000, seed=0)
    assert cloud[:, 2].min() >= STAGE_TOP_Z_M - 1e-6
    # behind the convex finger (x < its start face at TCP - 2 cm - thickness) no clay appeared
    x, after = x_profile(w)
    assert after[x < CX + 0.035 - 0.02 - 0.008].max() == 0.0


def test_pinching_air_changes_nothing():
    w = ClayWorld()
    w.reset(0.06)
    before = w.occ.copy()
    info = w.pinch([CX + 0.07, CY + 0.07, STAGE_TOP_Z_M + 0.03, 0, 0, 45, 0.01])
    assert np.array_equal(w.occ, before) and not info["contact"]


def wall_shape_after(d=0.010, rx=0.0):
    w = wall_world(x0=CX + 0.03, thickness=0.014, height=0.035)
    w.pinch(wall_pinch(CX + 0.037, d=d, rx=rx, z_above=0.025))
    x, prof = x_profile(w)
    z = (np.arange(w.shape[2]) + 0.5) * w.h
    filled = prof > 0.5
    rows = np.flatnonzero(filled.any(axis=0))
    top = z[rows.max()]
    mid = rows[len(rows) // 3]
    thickness = filled[:, mid].sum() * w.h
    lean = x[filled[:, rows.max() - 2]].mean() - x[filled[:, rows.min() + 2]].mean()
    return thickness, top, lean


def test_smaller_d_leaves_a_thinner_taller_wall():
    thick_wide, top_wide, _ = wall_shape_after(d=0.012)
    thick_narrow, top_narrow, _ = wall_shape_after(d=0.007)
    assert thick_narrow < thick_wide - 0.002
    assert top_narrow > top_wide + 0.002


def test_larger_rx_leaves_a_more_flared_wall():
    _, _, lean_upright = wall_shape_after(rx=0.0)
    _, _, lean_tilted = wall_shape_after(rx=30.0)
    assert lean_tilted > lean_upright + 0.005


@pytest.mark.parametrize(
    "dim, delta", [(0, 0.006), (1, 0.006), (2, 0.01), (3, 15.0), (4, 15.0), (5, 180.0), (6, 0.006)]
)
def test_every_action_dimension_changes_the_result(dim, delta):
    base = random_pinches(np.random.default_rng(5), 1)[0]
    base[6] = 0.01
    other = base.copy()
    other[dim] += delta
    a, b = ClayWorld(), ClayWorld()
    a.reset(0.06)
    b.reset(0.06)
    a.pinch(base)
    b.pinch(other)
    assert np.abs(a.occ - b.occ).sum() * a.h**3 > 1e-6  # > 1 cm^3 moved differently


def test_a_wall_squeezed_below_the_minimum_thickness_tears():
    w = wall_world()
    v0 = w.volume_m3()
    info = w.pinch(wall_pinch(CX + 0.035, d=0.003))
    assert info["torn"] and info["torn_volume_m3"] > 0
    assert w.volume_m3() == pytest.approx(v0 - info["torn_volume_m3"], rel=1e-4)
    ok = wall_world()
    assert not ok.pinch(wall_pinch(CX + 0.035, d=0.008))["torn"]


def test_bad_actions_raise_and_out_of_workspace_actions_are_clipped():
    w = ClayWorld()
    w.reset(0.06)
    with pytest.raises(ValueError, match="shape"):
        w.pinch(np.zeros(5))
    with pytest.raises(ValueError, match="NaN"):
        w.pinch([np.nan] * 7)
    info = w.pinch([CX, CY, 0.5, 0, 0, 0, 0.2])
    assert info["clipped"] and set(info["clipped_dims"]) == {"z_m", "d_m"}


def test_initial_cylinder_has_the_constant_volume_at_every_height():
    w = ClayWorld()
    for h in (0.05, 0.065, 0.08):
        w.reset(h)
        assert w.volume_m3() == pytest.approx(w.config.volume_m3, rel=1e-6)
        cloud = w.sample_surface(4000, seed=0)
        assert cloud[:, 2].max() - STAGE_TOP_Z_M == pytest.approx(h, abs=0.002)
    with pytest.raises(ValueError, match="height"):
        w.reset(0.1)
