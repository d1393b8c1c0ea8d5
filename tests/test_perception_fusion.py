"""The five-camera pipeline on simulated frames: accuracy, coverage, ICP, what reaches the cloud."""

import numpy as np
import pytest
from scipy.spatial import cKDTree

from pinchbot.frames import OBSERVATION_POSE, pose_matrix, tool_rotation
from pinchbot.metrics import bowl_axis_xy, bowl_radius, chamfer_distance
from pinchbot.perception.pipeline import fuse, fuse_detailed, rotation_angle_deg
from pinchbot.perception.rig import default_rig
from pinchbot.sim.cameras import LABELS, NoiseModel, SimCameras, surface_distance_m
from pinchbot.sim.demonstrator import demonstrate
from pinchbot.sim.world import ClayWorld

RIG = default_rig()


@pytest.fixture(scope="module")
def stages():
    """Clay states: a fresh cylinder and a deep 7 cm and a wide 12 cm demonstrator bowl, mid-way and final."""
    out = {}
    w = ClayWorld()
    w.reset(0.06, seed=0)
    out["cylinder"] = w.get_state()
    for h, d in ((0.08, 0.07), (0.06, 0.12)):
        ep = demonstrate(h, d, seed=3)
        w = ClayWorld()
        w.reset(h, seed=3)
        for k, a in enumerate(ep.actions, start=1):
            w.pinch(a)
            if k in (8, 14, ep.length):
                out[f"{d * 100:.0f}cm_{'final' if k == ep.length else f'pinch{k}'}"] = w.get_state()
    return out


def world_at(state) -> ClayWorld:
    w = ClayWorld()
    w.set_state(state)
    return w


@pytest.mark.parametrize("name", ["cylinder", "7cm_pinch8", "7cm_final", "12cm_pinch8", "12cm_final"])
def test_fused_cloud_lies_within_2mm_of_the_true_surface(stages, name):
    world = world_at(stages[name])
    fusion = fuse_detailed(SimCameras(RIG, seed=1).capture(world), RIG)
    # Cloud -> surface: every fused point is a measured point, so this is the sensor + pipeline error.
    assert surface_distance_m(world, fusion.cloud).mean() < 0.002
    # Surface -> cloud: dense samples of the true surface against everything the cameras kept
    # (a 2048-point cloud alone sits ~2 mm from a dense surface even when sampled on it exactly).
    seen = np.concatenate([c.points_m for c in fusion.clouds.values()])
    dense = world.sample_surface(20000, seed=5)
    assert cKDTree(seen).query(dense)[0].mean() < 0.002
    # And the 2048 points are as close to an oracle observation as another oracle observation is,
    # within 1 mm of Chamfer distance (the sampling floor is ~4 mm).
    oracle_a, oracle_b = world.sample_surface(2048, seed=6), world.sample_surface(2048, seed=7)
    assert chamfer_distance(fusion.cloud, oracle_a) < chamfer_distance(oracle_b, oracle_a) + 0.001


@pytest.mark.parametrize("name", ["7cm_pinch14", "7cm_final", "12cm_pinch14"])
def test_wrist_camera_covers_the_inside_of_the_bowl_that_the_side_cameras_miss(stages, name):
    world = world_at(stages[name])
    fusion = fuse_detailed(SimCameras(RIG, seed=2).capture(world), RIG)
    dense = world.sample_surface(20000, seed=5)
    r = np.linalg.norm(dense[:, :2] - bowl_axis_xy(dense), axis=1)
    rim_z = np.percentile(dense[:, 2], 98)
    inside = dense[
        (r < 0.6 * bowl_radius(dense)) & (dense[:, 2] < rim_z - 0.01)
    ]  # below the rim, inside the wall
    assert len(inside) > 500

    def covered(points):
        return float((cKDTree(points).query(inside)[0] < 0.003).mean())

    side = np.concatenate([fusion.clouds[c.name].points_m for c in RIG.fixed])
    seen = np.concatenate([c.points_m for c in fusion.clouds.values()])
    fused_cover, side_cover = covered(seen), covered(side)
    assert side_cover < 0.35, f"side cameras alone cover {side_cover:.0%} of the inside"
    assert fused_cover > 0.6 and fused_cover > side_cover + 0.35, (fused_cover, side_cover)

    # The 2048 points keep the inside: 45-60 % as many fall there as in an oracle observation (bound 30 %).
    def share_inside(cloud):
        return float((cKDTree(inside).query(cloud)[0] < 0.002).mean())

    assert share_inside(fusion.cloud) > 0.3 * share_inside(world.sample_surface(2048, seed=8))


@pytest.mark.parametrize(("name", "seed"), [("7cm_pinch8", 0), ("7cm_final", 1), ("12cm_pinch8", 2)])
def test_icp_recovers_a_5mm_3deg_wrist_error(stages, name, seed):
    world = world_at(stages[name])
    noise = NoiseModel(wrist_error_m=0.005, wrist_error_deg=3.0)
    cams = SimCameras(RIG, noise=noise, seed=seed)
    fusion = fuse_detailed(cams.capture(world), RIG)
    T_reported = OBSERVATION_POSE @ RIG.wrist.T_ee_cam
    truth = cams.last_truth["wrist"]["T_base_cam"] @ np.linalg.inv(
        T_reported
    )  # the correction ICP should find
    residual = np.linalg.inv(truth) @ fusion.icp.T
    pts = world.sample_surface(4000, seed=0).astype(float)

    def moved_mm(T):
        return 1000 * np.linalg.norm(pts @ T[:3, :3].T + T[:3, 3] - pts, axis=1).mean()

    assert moved_mm(np.linalg.inv(truth)) > 5.0  # the injected error is large on the clay
    assert moved_mm(residual) < 1.0
    assert rotation_angle_deg(residual) < 0.5


def test_icp_keeps_a_round_cylinder_on_its_surface(stages):
    # A surface of revolution does not fix the turn about its axis, so there only the cloud is checked.
    world = world_at(stages["cylinder"])
    fusion = fuse_detailed(
        SimCameras(RIG, noise=NoiseModel(wrist_error_m=0.005, wrist_error_deg=3.0)).capture(world), RIG
    )
    assert fusion.icp is not None
    assert surface_distance_m(world, fusion.clouds["wrist"].points_m).mean() < 0.001


def test_stage_background_and_finger_pixels_never_reach_the_fused_cloud(stages):
    world = world_at(stages["12cm_pinch8"])
    # Fingers open in the bowl, inside the crop box, seen by the side cameras and the wrist camera.
    pinch = pose_matrix((0.63, 0.035, 0.115), tool_rotation(10.0, 0.0, 90.0))
    cams = SimCameras(RIG, seed=4)
    frames = cams.capture(world, T_base_ee=pinch)
    seen = {name: np.bincount(t["labels"].ravel(), minlength=5) for name, t in cams.last_truth.items()}
    assert sum(seen[c.name][LABELS["finger"]] for c in RIG.fixed) > 2000
    assert all(s[LABELS["stage"]] > 1000 for s in seen.values())
    with pytest.warns(
        UserWarning, match="'wrist': no valid depth"
    ):  # the clay is nearer than its 15 cm range
        fusion = fuse_detailed(frames, RIG, n_points=8192)
    for name, cc in fusion.clouds.items():
        labels = cams.last_truth[name]["labels"].ravel()[cc.pixel]
        assert np.all(labels == LABELS["clay"]), (name, np.bincount(labels))
    labels = np.array(
        [
            cams.last_truth[fusion.cameras[c]]["labels"].ravel()[p]
            for c, p in zip(fusion.source_camera, fusion.source_pixel)
        ]
    )
    assert np.all(labels == LABELS["clay"])


def test_exactly_2048_points_and_the_same_seed_gives_the_same_cloud(stages):
    world = world_at(stages["7cm_final"])
    frames = SimCameras(RIG, seed=0).capture(world)
    a, b, c = fuse(frames, RIG, seed=0), fuse(frames, RIG, seed=0), fuse(frames, RIG, seed=1)
    assert a.shape == (2048, 3) and a.dtype == np.float32
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    again = SimCameras(RIG, seed=0).capture(world)
    np.testing.assert_array_equal(fuse(again, RIG, seed=0), a)  # same render seed, same frames
    assert fuse(frames[:1], RIG, n_points=300).shape == (300, 3)
    with pytest.warns(UserWarning, match="points repeat"):
        assert fuse(frames[:1], RIG, n_points=50000).shape == (50000, 3)
