"""The augmented data are physically consistent: replaying a demonstration's rotated actions in the
clay world reproduces the rotated states (paper Sec. III-D; docs/conventions.md [bugs] 1: the reference
rotated clouds only)."""

from __future__ import annotations

import numpy as np
import pytest

world_mod = pytest.importorskip("pinchbot.sim.world")

from pinchbot.data.augmentation import rotate_actions, rotate_cloud_np  # noqa: E402
from pinchbot.frames import STAGE_CENTER_XY_M, in_rz_gap  # noqa: E402
from pinchbot.metrics import chamfer_distance  # noqa: E402

DENSE = 200_000  # points per dense sample; two independent samples of one bowl differ by ~0.45 mm CD
TOLERANCE_MM = 1.5
HEIGHT_M = 0.06
MAX_REPLAYED = 10  # actions replayed (a ring and a half of pinches; each replay step samples 200k points)


def demonstration_actions() -> np.ndarray:
    """A demonstration's actions: the scripted demonstrator's when it exists, else pinches around the wall."""
    try:
        from pinchbot.sim.demonstrator import demonstrate
    except ImportError:
        r = world_mod.cylinder_radius_m(HEIGHT_M, world_mod.SimConfig().volume_m3)
        phi = np.deg2rad(20.0 + 30.0 * np.arange(8))
        return np.stack(
            [
                STAGE_CENTER_XY_M[0] + r * np.cos(phi),
                STAGE_CENTER_XY_M[1] + r * np.sin(phi),
                np.full(8, 0.13),
                np.full(8, 5.0),
                np.zeros(8),
                np.rad2deg(phi) - 90.0,
                np.full(8, 0.012),
            ],
            axis=-1,
        )
    return demonstrate(height_m=HEIGHT_M, diameter_m=0.10, seed=3).actions.astype(np.float64)


def executable_prefix(actions: np.ndarray) -> tuple[float, int]:
    """(angle, n): an augmentation angle (2-degree steps, at least 10 deg off the voxel grid's
    90-degree symmetries, as close to 180 deg as possible so that rotating matters) whose rotated
    actions stay executable longest, and how many leading actions that is. A rotated Rz in the
    wrist's gap (207, 243) deg is clipped to the window edge, so from there on the rotated data are
    only approximately the rotated pinches; the claim is checked on the exact part."""
    scored = []
    for angle in np.arange(2.0, 360.0, 2.0):
        if not 10.0 <= angle % 90.0 <= 80.0:
            continue
        clipped = [bool(world_mod.clip_to_workspace(a)[1]) for a in rotate_actions(actions, angle)]
        bad = in_rz_gap(actions[:, 5] + angle) | np.array(clipped)
        n = int(np.argmax(bad)) if bad.any() else len(actions)
        scored.append((-n, abs(angle - 180.0), float(angle)))
    n, _, angle = min(scored)
    if -n < 5:
        pytest.skip("no augmentation angle keeps 5 rotated actions executable")
    return angle, -n


def replay(actions: np.ndarray) -> list[np.ndarray]:
    world = world_mod.ClayWorld(world_mod.SimConfig(), seed=0)
    world.reset(height_m=HEIGHT_M)
    dense = []
    for k, a in enumerate(actions):
        world.pinch(a)
        dense.append(world.sample_surface(DENSE, seed=1000 + k))
    return dense


@pytest.fixture(scope="module")
def replays():
    actions = demonstration_actions()
    angle, n = executable_prefix(actions)
    actions = actions[: min(n, MAX_REPLAYED)]
    original = replay(actions)
    rotated = replay(rotate_actions(actions, angle))
    return angle, original, rotated


def test_rotated_actions_replayed_in_the_simulator_reproduce_the_rotated_states(replays):
    angle, original, rotated = replays
    cd_mm = [chamfer_distance(rotate_cloud_np(a, angle), b) * 1000 for a, b in zip(original, rotated)]
    assert max(cd_mm) <= TOLERANCE_MM, (
        f"rotation by {angle} deg: CD per step [mm] {np.round(cd_mm, 2).tolist()}"
    )


def test_rotating_actions_with_clouds_is_consistent_where_the_reference_augmentation_is_not(replays):
    """Rotated actions reproduce the rotated states far better than the reference's augmentation
    (clouds rotated, actions not) or a rotation in the wrong sense."""
    angle, original, rotated = replays

    def cd_mm(a, b):  # on every 4th point: the margins below are wide, the sampling floor ~0.9 mm
        return chamfer_distance(a[::4], b[::4]) * 1000

    for k in (0, len(original) // 2, len(original) - 1):
        ours = cd_mm(rotate_cloud_np(original[k], angle), rotated[k])
        reference = cd_mm(rotate_cloud_np(original[k], angle), original[k])
        wrong_sense = cd_mm(rotate_cloud_np(original[k], -angle), rotated[k])
        assert ours < 4.0, f"step {k}: rotated replay CD {ours:.2f} mm"
        assert reference > 1.5 * ours and wrong_sense > 1.5 * ours, (k, ours, reference, wrong_sense)
