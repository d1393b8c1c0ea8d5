"""Training samples: gamma (binary / progress), sub-goal clamping, previous action, rotation of
clouds AND actions, normalisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from pinchbot.config import ConfigError
from pinchbot.data.augmentation import rotate_actions, rotate_episode
from pinchbot.data.normalizer import Normalizer
from pinchbot.data.sampler import SamplerConfig, TrainingSampler
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.frames import HOME_ACTION, RZ_WINDOW_DEG, STAGE_CENTER_XY_M

N = 256


@pytest.fixture(scope="module")
def episodes():
    return [synthetic_episode(n, n_points=N, seed=i) for i, n in enumerate((5, 12, 21, 27))]


@pytest.fixture(scope="module")
def norm(episodes):
    return Normalizer.fit(episodes, rotation_step_deg=2.0)


def sampler(episodes, norm, **kw):
    return TrainingSampler(episodes, norm, SamplerConfig(n_points=N, **kw))


def all_samples(s, angles=None):
    idx = torch.arange(len(s))
    return idx, s.get_batch(idx, angles)


def test_binary_gamma_is_plus_one_exactly_once_per_episode_at_its_last_action(episodes, norm):
    s = sampler(episodes, norm, rotation_step_deg=0.0)
    idx, b = all_samples(s)
    gamma = b["action"][..., 7].numpy()
    assert set(np.unique(gamma)) <= {-1.0, 1.0}
    assert (b["prev_action"][:, 7] == -1).all()
    for i in idx.tolist():
        e, t = s.episode_and_step(i)
        T = episodes[e].length
        real = np.arange(t, t + s.cfg.horizon) <= T - 1  # window entries that are real actions
        g = gamma[i]
        expected = np.where(np.arange(t, t + s.cfg.horizon) >= T - 1, 1.0, -1.0)
        assert np.array_equal(g, expected), (e, t)
        # +1 among real actions only where the window contains the episode's last action
        assert (g[real] == 1).sum() == (1 if t + s.cfg.horizon > T - 1 else 0)
    # over an episode, the real action at each index t carries +1 only at t = T-1
    for e in range(len(episodes)):
        first = [i for i in idx.tolist() if s.episode_and_step(i)[0] == e]
        assert (gamma[first, 0] == 1).sum() == 1 and gamma[first[-1], 0] == 1


def test_progress_gamma_is_monotone_from_minus_one_to_plus_one(episodes, norm):
    s = sampler(episodes, norm, guidance="progress", rotation_step_deg=0.0)
    idx, b = all_samples(s)
    gamma = b["action"][..., 7].numpy()
    for e, ep in enumerate(episodes):
        rows = [i for i in idx.tolist() if s.episode_and_step(i)[0] == e]
        per_step = gamma[rows, 0]  # gamma of the action at t, t = 0 .. T-1
        assert np.allclose(per_step, np.linspace(-1, 1, ep.length), atol=1e-6)
        assert np.all(np.diff(gamma[rows], axis=1) >= 0)  # within each window too (padding stays at +1)


def test_subgoal_windows_clamp_to_the_final_state_never_past_it(episodes, norm):
    s = sampler(episodes, norm, conditioning="subgoal", rotation_step_deg=0.0)
    assert s.cfg.n_subgoals == 2
    idx, b = all_samples(s)
    assert b["subgoals"].shape == (len(s), 2, N, 3)
    for i in idx.tolist():
        e, t = s.episode_and_step(i)
        clouds = norm.normalize_cloud(episodes[e].clouds)
        T = episodes[e].length
        for j in range(2):
            want = clouds[min(t + (j + 1) * 8, T)]
            assert np.allclose(b["subgoals"][i, j].numpy(), want, atol=1e-6), (e, t, j)
        assert np.allclose(b["goal"][i].numpy(), clouds[T], atol=1e-6)
        assert np.allclose(b["state"][i].numpy(), clouds[t], atol=1e-6)


def test_previous_action_is_home_at_the_start_and_chunks_repeat_the_last_action(episodes, norm):
    s = sampler(episodes, norm, rotation_step_deg=0.0)
    idx, b = all_samples(s)
    for i in idx.tolist():
        e, t = s.episode_and_step(i)
        acts = episodes[e].actions
        prev = HOME_ACTION[:7] if t == 0 else acts[t - 1]
        assert np.allclose(norm.unnormalize_prev_action(b["prev_action"][i].numpy())[:7], prev, atol=1e-5)
        want = acts[np.minimum(np.arange(t, t + 16), len(acts) - 1)]
        assert np.allclose(norm.unnormalize_action(b["action"][i].numpy())[:, :7], want, atol=1e-5)


@pytest.mark.parametrize("action_frame", ["world", "radial", "polar"])
def test_rotation_augmentation_rotates_actions_with_clouds(episodes, action_frame):
    norm = Normalizer.fit(episodes, rotation_step_deg=2.0, action_frame=action_frame)
    s = sampler(episodes, norm, conditioning="subgoal", rotation_step_deg=2.0)
    idx = torch.arange(len(s))
    angles = (torch.arange(len(s)) * 37 % 180).float() * 2.0
    b = s.get_batch(idx, angles)
    for i in idx.tolist()[::3]:
        e, t = s.episode_and_step(i)
        rot = rotate_episode(episodes[e], float(angles[i]))
        T = rot.length
        assert np.allclose(norm.unnormalize_cloud(b["state"][i].numpy()), rot.clouds[t], atol=2e-6)
        assert np.allclose(norm.unnormalize_cloud(b["goal"][i].numpy()), rot.clouds[T], atol=2e-6)
        assert np.allclose(
            norm.unnormalize_cloud(b["subgoals"][i, 0].numpy()), rot.clouds[min(t + 8, T)], atol=2e-6
        )
        chunk = norm.unnormalize_action(b["action"][i].numpy())[:, :7]
        assert np.allclose(chunk, rot.actions[np.minimum(np.arange(t, t + 16), T - 1)], atol=1e-4)
        prev = norm.unnormalize_prev_action(b["prev_action"][i].numpy())[:7]
        want_prev = (
            rotate_actions(HOME_ACTION[:7].astype(np.float64), float(angles[i]))
            if t == 0
            else rot.actions[t - 1]
        )
        assert np.allclose(prev, want_prev, atol=1e-4)


def test_rotation_moves_the_pinch_with_the_clay(episodes):
    """The pinch keeps its place relative to the clay: same distance to the stage axis, polar angle
    and Rz both advance by the rotation; z, Rx, Ry, d unchanged; Rz stays in the window."""
    ep = episodes[-1]
    for angle in (2.0, 90.0, 178.0, 358.0):
        rot = rotate_episode(ep, angle)
        c = np.asarray(STAGE_CENTER_XY_M)
        r0, r1 = np.linalg.norm(ep.actions[:, :2] - c, axis=1), np.linalg.norm(rot.actions[:, :2] - c, axis=1)
        assert np.allclose(r0, r1, atol=1e-6)
        phi0 = np.arctan2(*(ep.actions[:, :2] - c).T[::-1])
        phi1 = np.arctan2(*(rot.actions[:, :2] - c).T[::-1])
        assert np.allclose(np.remainder(np.rad2deg(phi1 - phi0) - angle + 180, 360) - 180, 0, atol=1e-3)
        assert np.array_equal(rot.actions[:, [2, 3, 4, 6]], ep.actions[:, [2, 3, 4, 6]])
        assert np.all((rot.actions[:, 5] >= RZ_WINDOW_DEG[0]) & (rot.actions[:, 5] <= RZ_WINDOW_DEG[1]))
        in_window = ~(
            (np.remainder(ep.actions[:, 5] + angle, 360) > 207)
            & (np.remainder(ep.actions[:, 5] + angle, 360) < 243)
        )
        d = np.remainder(rot.actions[in_window, 5] - ep.actions[in_window, 5] - angle + 180, 360) - 180
        assert np.allclose(d, 0, atol=1e-3)
        assert np.allclose(
            np.linalg.norm(rot.clouds[..., :2] - c, axis=-1),
            np.linalg.norm(ep.clouds[..., :2] - c, axis=-1),
            atol=1e-6,
        )


def test_random_batches_are_seeded_and_cover_rotations(episodes, norm):
    a = sampler(episodes, norm).sample_batch(32, generator=torch.Generator().manual_seed(5))
    b = sampler(episodes, norm).sample_batch(32, generator=torch.Generator().manual_seed(5))
    assert all(torch.equal(a[k], b[k]) for k in a)
    s = sampler(episodes, norm)
    assert len(s) == sum(ep.length for ep in episodes) and s.n_rotations == 180
    for v in s.sample_batch(8).values():
        assert v.dtype == torch.float32 and torch.isfinite(v).all()


def test_fewer_points_than_stored_picks_a_subset(episodes, norm):
    s = TrainingSampler(episodes, norm, SamplerConfig(n_points=64))
    b = s.sample_batch(4)
    assert b["state"].shape == (4, 64, 3) and b["goal"].shape == (4, 64, 3)
    with pytest.raises(ValueError, match="n_points"):
        TrainingSampler(episodes, norm, SamplerConfig(n_points=N + 1))


def test_sampler_warns_when_normaliser_does_not_cover_augmentation(episodes):
    with pytest.warns(UserWarning, match="rotation_step_deg"):
        TrainingSampler(episodes, Normalizer.fit(episodes), SamplerConfig(n_points=N))


@pytest.mark.parametrize(
    "field,value",
    [
        ("horizon", 0),
        ("guidance", "linear"),
        ("conditioning", "image"),
        ("rotation_step_deg", -2.0),
        ("subgoal_step", 0),
        ("n_points", 0),
    ],
)
def test_sampler_config_rejects_bad_values_by_name(field, value):
    with pytest.raises(ConfigError, match=field):
        SamplerConfig(**{field: value})


def test_normaliser_maps_actions_to_unit_range_and_back(episodes, norm):
    acts = np.concatenate([ep.actions for ep in episodes])
    plain = Normalizer.fit(episodes)
    n = plain.normalize_action(acts)
    assert np.allclose(n.min(0), -1, atol=1e-6) and np.allclose(n.max(0), 1, atol=1e-6)
    a8 = np.concatenate([acts, np.full((len(acts), 1), 0.3, np.float32)], axis=1)
    n8 = plain.normalize_action(a8)
    assert np.all(n8[:, 7] == np.float32(0.3))  # gamma passes through
    assert np.allclose(plain.unnormalize_action(n8), a8, atol=1e-5)
    t = torch.as_tensor(a8)
    assert torch.allclose(plain.unnormalize_action(plain.normalize_action(t)), t, atol=1e-5)
    p = episodes[0].clouds[0]
    assert np.allclose(plain.normalize_cloud(p), (p - np.array([0.630, -0.0054, 0.074])) * 10, atol=1e-6)
    assert np.allclose(plain.unnormalize_cloud(plain.normalize_cloud(p)), p, atol=1e-6)


def test_normaliser_zero_range_dimension_does_not_divide_by_zero():
    ep = synthetic_episode(6, n_points=16)
    ep.actions[:, 6] = 0.012
    n = Normalizer.fit([ep])
    out = n.normalize_action(ep.actions)
    assert np.all(np.isfinite(out)) and np.allclose(out[:, 6], 0.0)
    assert np.allclose(n.unnormalize_action(out), ep.actions, atol=1e-6)


def test_normaliser_statistics_survive_state_dict_and_json(norm, tmp_path):
    from pinchbot.utils.checkpoint import load_weights, save_weights

    save_weights(tmp_path / "n.safetensors", norm.state_dict())
    tensors, _ = load_weights(tmp_path / "n.safetensors")
    for other in (Normalizer.from_state_dict(tensors), Normalizer.from_json(norm.to_json())):
        assert np.array_equal(other.action_min, norm.action_min) and np.array_equal(
            other.action_max, norm.action_max
        )
        assert np.array_equal(other.cloud_center, norm.cloud_center) and other.cloud_scale == norm.cloud_scale
    with pytest.raises(ValueError, match="7 entries"):
        Normalizer(np.zeros(6), np.ones(6))


@pytest.mark.parametrize("frame", ["radial", "polar"])
def test_radial_and_polar_action_frames_are_rotation_invariant_and_round_trip(episodes, frame):
    norm = Normalizer.fit(episodes, rotation_step_deg=2.0, action_frame=frame)
    world = Normalizer.fit(episodes, rotation_step_deg=2.0)
    invariant = [0, 2, 3, 4, 5, 6] if frame == "polar" else [2, 3, 4, 5, 6]
    a = np.concatenate([ep.actions for ep in episodes]).astype(np.float64)
    for angle in (34.0, 178.0, 300.0):
        rot = rotate_actions(a, angle)
        # Where the window wrap did not clip Rz (the gap), the network sees the same Rz (and radius).
        unclipped = np.abs(np.remainder(rot[:, 5] - a[:, 5] - angle + 180.0, 360.0) - 180.0) < 1e-6
        assert unclipped.sum() > len(a) // 2
        n_rot, n_a = norm.normalize_action(rot)[unclipped], norm.normalize_action(a)[unclipped]
        assert np.allclose(n_rot[:, invariant], n_a[:, invariant], atol=1e-6)
        assert not np.allclose(
            world.normalize_action(rot)[unclipped, 5], world.normalize_action(a)[unclipped, 5]
        )
        assert np.allclose(norm.unnormalize_action(norm.normalize_action(rot)), rot, atol=1e-9)
        t = torch.tensor(rot, dtype=torch.float32)
        assert torch.allclose(norm.unnormalize_action(norm.normalize_action(t)), t, atol=1e-4)
    # Any network output decodes to an executable Rz.
    out = norm.unnormalize_action(np.random.default_rng(0).uniform(-1.5, 1.5, (500, 7)))
    assert np.all((out[:, 5] >= RZ_WINDOW_DEG[0]) & (out[:, 5] <= RZ_WINDOW_DEG[1]))
    for other in (Normalizer.from_json(norm.to_json()), Normalizer.from_state_dict(norm.state_dict())):
        assert other.action_frame == frame and np.array_equal(other.action_min, norm.action_min)
    with pytest.raises(ValueError, match="action frame"):
        Normalizer(np.zeros(7), np.ones(7), action_frame="cylindrical")


def _ring_actions(n=8, step_deg=60.0, start_deg=100.0, radius_m=0.04):
    """Pinches going round the stage axis by ``step_deg`` each (crossing phi = +-180 deg), Rz radial."""
    phi = start_deg + step_deg * np.arange(n)
    x = STAGE_CENTER_XY_M[0] + radius_m * np.cos(np.deg2rad(phi))
    y = STAGE_CENTER_XY_M[1] + radius_m * np.sin(np.deg2rad(phi))
    rz = (phi + 90.0 + 180.0) % 360.0 - 180.0
    rz = np.where(rz < RZ_WINDOW_DEG[0], rz + 360.0, rz)
    z = np.full(n, 0.115)
    return np.stack([x, y, z, np.zeros(n), np.zeros(n), rz, np.full(n, 0.012)], axis=1)


def test_polar_step_chunks_have_no_jump_at_the_phi_seam_and_round_trip(episodes):
    acts = _ring_actions()
    polar = Normalizer.fit(episodes, rotation_step_deg=2.0, action_frame="polar")
    step = Normalizer.fit(episodes, rotation_step_deg=2.0, action_frame="polar-step")
    prev, chunk = acts[0], acts[1:]
    # In "polar" the chunk's phi column jumps where phi wraps; in "polar-step" it is the constant step.
    assert np.abs(np.diff(polar.normalize_chunk(chunk, prev)[:, 1])).max() > 1.5
    z = step.normalize_chunk(chunk, prev)
    np.testing.assert_allclose(z[:, 1], z[0, 1], atol=1e-9)
    np.testing.assert_allclose(step.unnormalize_chunk(z, prev), chunk, atol=1e-9)
    np.testing.assert_allclose(
        polar.unnormalize_chunk(polar.normalize_chunk(chunk, prev), prev), chunk, atol=1e-9
    )
    # Other frames: a chunk is normalised action by action, as before.
    np.testing.assert_array_equal(polar.normalize_chunk(chunk, prev), polar.normalize_action(chunk))


def test_polar_step_samples_decode_to_the_rotated_demonstration(episodes):
    norm = Normalizer.fit(episodes, rotation_step_deg=2.0, action_frame="polar-step")
    s = sampler(episodes, norm, rotation_step_deg=2.0)
    idx = torch.arange(len(s))
    angles = (idx * 37 % 180).float() * 2.0
    b = s.get_batch(idx, angles)
    for i in idx.tolist()[::5]:
        e, t = s.episode_and_step(i)
        rot = rotate_episode(episodes[e], float(angles[i]))
        prev = norm.unnormalize_prev_action(b["prev_action"][i].numpy())[:7]
        chunk = norm.unnormalize_chunk(b["action"][i].numpy(), prev)[:, :7]
        assert np.allclose(chunk, rot.actions[np.minimum(np.arange(t, t + 16), rot.length - 1)], atol=1e-4)
