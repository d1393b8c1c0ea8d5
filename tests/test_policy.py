"""The policy network and the run-time policy: conditioning layout, U-Net, action queue, seeding.

No training here (see test_train.py and test_policy_overfit.py); weights are a seeded random init.
"""

import numpy as np
import pytest
import torch

from pinchbot.config import load_config
from pinchbot.data.augmentation import canonical_angle_deg, rotate_actions, rotate_cloud_np
from pinchbot.data.normalizer import Normalizer
from pinchbot.data.sampler import TrainingSampler
from pinchbot.data.synthetic import synthetic_episode
from pinchbot.frames import HOME_ACTION, STAGE_CENTER_XY_M, polar_angle_deg
from pinchbot.metrics import bowl_radius
from pinchbot.models.unet import UNET_PRESETS, ConditionalUnet1D
from pinchbot.policy.modeling import (
    SHAPE_FEATURES,
    PolicyModel,
    make_inference_scheduler,
    sector_features,
    shape_features,
)
from pinchbot.policy.policy import PinchBotPolicy
from pinchbot.policy.steered import steered_from_base
from pinchbot.policy.train import TrainConfig

TINY = [
    "sampler.n_points=64",
    "policy.encoder.preset=small",
    "policy.unet_preset=small",
    "policy.down_dims=[16,32,64]",
    "policy.embed_dim=32",
    "policy.head_hidden=[64,64]",
    "policy.inference_scheduler=ddim",
    "policy.num_inference_steps=4",
]


def _setup(*overrides, n_points=96):
    cfg = load_config(TrainConfig, None, TINY + list(overrides))
    episodes = [synthetic_episode(12, n_points, seed=s, diameter_m=d) for s, d in [(0, 0.08), (1, 0.12)]]
    normalizer = Normalizer.fit(episodes, cfg.sampler.rotation_step_deg)
    torch.manual_seed(0)
    model = PolicyModel(cfg.spec()).eval()
    return cfg, episodes, normalizer, model


def _obs(ep, t=0, subgoals=False):
    obs = {"point_cloud": ep.clouds[t], "agent_pos": HOME_ACTION, "goal": ep.clouds[-1]}
    if subgoals:
        obs["subgoals"] = ep.clouds[[min(t + 8, ep.length), min(t + 16, ep.length)]]
    return obs


def test_unet_presets_have_the_reference_and_cpu_widths():
    assert UNET_PRESETS["paper"]["down_dims"] == (256, 512, 1024)
    assert UNET_PRESETS["small"]["down_dims"] == (32, 64, 128)


def test_unet_output_depends_on_condition_and_diffusion_step():
    torch.manual_seed(0)
    net = ConditionalUnet1D(8, 10, down_dims=(16, 32, 64), step_embed_dim=16).eval()
    x, c = torch.randn(2, 16, 8), torch.randn(2, 10)
    y = net(x, torch.tensor([3, 3]), c)
    assert y.shape == (2, 16, 8)
    assert not torch.allclose(y, net(x, torch.tensor([50, 50]), c))  # FiLM sees the step embedding
    assert not torch.allclose(y, net(x, 3, c + 1.0))  # ... and the global condition
    with pytest.raises(ValueError, match="divisible by 4"):
        net(torch.randn(1, 10, 8), 0, torch.randn(1, 10))


def test_goal_conditioning_is_state_embedding_previous_action_goal_embedding():
    cfg, episodes, normalizer, model = _setup()
    batch = TrainingSampler(episodes, normalizer, cfg.sampler).get_batch([0, 5, 13])
    with torch.no_grad():
        cond = model.condition(batch)
        e = cfg.policy.embed_dim
        assert cond.shape == (3, 2 * e + 8)
        torch.testing.assert_close(cond[:, :e], model.embed(batch["state"]))
        torch.testing.assert_close(cond[:, e : e + 8], batch["prev_action"])
        torch.testing.assert_close(cond[:, e + 8 :], model.embed(batch["goal"]))  # one shared encoder + head


def test_shape_features_append_each_clouds_bowl_radius_and_height_in_cm_and_ignore_rotations():
    cfg, episodes, normalizer, model = _setup("policy.shape_features=true")
    batch = TrainingSampler(episodes, normalizer, cfg.sampler).get_batch([0, 5, 13])
    e = cfg.policy.embed_dim
    with torch.no_grad():
        cond = model.condition(batch)
        assert cond.shape == (3, 2 * e + 8 + 2 * SHAPE_FEATURES) == (3, model.cond_dim)
        # the encoder and head are built before the U-Net: same seed, same prefix as without the features
        torch.testing.assert_close(cond[:, : 2 * e + 8], _setup()[3].condition(batch))
        state_f, goal_f = cond[:, 2 * e + 8 :].reshape(3, 2, SHAPE_FEATURES).unbind(1)
    for i in range(3):  # the 95 % radius is metrics.bowl_radius of the cloud in metres, in cm
        for feats, key in ((state_f, "state"), (goal_f, "goal")):
            metres = normalizer.unnormalize_cloud(batch[key][i].double().numpy())
            assert feats[i, 0].item() == pytest.approx(100 * bowl_radius(metres), abs=1e-3)
            assert feats[i, 2].item() > feats[i, 3].item()  # the 95 % height is above the mean height
    assert goal_f[2, 0] - goal_f[0, 0] == pytest.approx(2.0, abs=0.3)  # the 12 vs the 8 cm bowl
    cloud = batch["state"]
    c, s = np.cos(np.deg2rad(73.0)), np.sin(np.deg2rad(73.0))
    rot = torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=cloud.dtype)
    shifted = cloud @ rot.T + torch.tensor([0.05, -0.02, 0.0])  # about another vertical axis
    torch.testing.assert_close(shape_features(shifted), shape_features(cloud), atol=1e-5, rtol=0)


def test_sector_features_are_each_sectors_95_percent_rim_radius_about_the_stage_centre_and_turn_with_it():
    cfg, episodes, normalizer, model = _setup("policy.shape_features=true", "policy.sector_features=12")
    batch = TrainingSampler(episodes, normalizer, cfg.sampler).get_batch([0, 5, 13])
    e = cfg.policy.embed_dim
    with torch.no_grad():
        cond = model.condition(batch)
    assert cond.shape == (3, 2 * e + 8 + 2 * SHAPE_FEATURES + 2 * 12) == (3, model.cond_dim)
    state_s, goal_s = cond[:, 2 * e + 8 + 2 * SHAPE_FEATURES :].reshape(3, 2, 12).unbind(1)
    for i in range(3):  # numpy's inverted-CDF quantile of each 30 deg sector's radii, in cm
        for feats, key in ((state_s, "state"), (goal_s, "goal")):
            xy = normalizer.unnormalize_cloud(batch[key][i].double().numpy())[:, :2] - STAGE_CENTER_XY_M
            angle, radius = np.rad2deg(np.arctan2(xy[:, 1], xy[:, 0])), np.linalg.norm(xy, axis=1)
            sector = np.floor((angle + 180.0) / 30.0).astype(int)
            expected = [
                100 * np.quantile(radius[sector == j], 0.95, method="inverted_cdf") for j in range(12)
            ]
            np.testing.assert_allclose(feats[i].numpy(), expected, atol=1e-4)
    assert (goal_s[2] - goal_s[0]).mean() == pytest.approx(2.0, abs=0.4)  # the 12 vs the 8 cm bowl
    # A quarter turn of the scene about the stage centre moves every sector's radius 3 sectors on.
    cloud = batch["state"]
    turned = torch.stack([-cloud[..., 1], cloud[..., 0], cloud[..., 2]], dim=-1)
    torch.testing.assert_close(sector_features(turned, 12), sector_features(cloud, 12).roll(3, dims=-1))
    # Two points, 4 and 5 cm out, just below and above phi = 0: sectors 1 and 2 of 4; 0 and 3 are empty.
    two = torch.tensor([[[0.4, -0.01, 0.0], [0.5, 0.01, 0.0]]])
    torch.testing.assert_close(
        sector_features(two, 4), torch.tensor([[0.0, 4.0, 5.0, 0.0]]), atol=2e-3, rtol=0
    )


@pytest.mark.parametrize("frame", ["polar", "polar-step"])
def test_canonical_rotation_shows_the_network_every_sample_with_the_previous_action_at_polar_angle_0(frame):
    cfg, episodes, normalizer, _ = _setup(f"policy.action_frame={frame}")
    normalizer = Normalizer.fit(episodes, cfg.sampler.rotation_step_deg, action_frame=frame)
    plain = TrainingSampler(episodes, normalizer, cfg.sampler)
    canonical = TrainingSampler(episodes, normalizer, cfg.sampler, canonical=True)
    idx = torch.tensor([0, 1, 5, 13, 20])  # t = 0 (home) and later steps of both episodes
    batch = canonical.sample_batch(5, generator=torch.Generator().manual_seed(1))
    # polar angle 0 normalised: the home pose turned there
    at_zero = rotate_actions(HOME_ACTION[:7], canonical_angle_deg(HOME_ACTION))
    zero_phi = float(normalizer.normalize_prev_action(at_zero)[1])
    prev_phi = batch["prev_action"][:, 1]
    torch.testing.assert_close(prev_phi, torch.full((5,), zero_phi), atol=1e-4, rtol=0)
    assert plain.sample_batch(5)["prev_action"][:, 1].std() > 0.1  # augmented: anywhere around the stage
    # ... which is the plain sampler's batch rotated by minus the previous action's polar angle
    prev = [episodes[e].actions[t - 1] if t else HOME_ACTION for e, t in map(plain.episode_and_step, idx)]
    angles = torch.tensor([float(canonical_angle_deg(p)) for p in prev])
    ours, theirs = canonical.get_batch(idx), plain.get_batch(idx, angles)
    for key in ours:
        torch.testing.assert_close(ours[key], theirs[key])
    with pytest.raises(ValueError, match="canonical sampler rotates each sample itself"):
        canonical.get_batch(idx, angles)


def test_a_canonical_rotation_policy_is_equivariant_to_rotations_of_the_scene_about_the_stage_axis():
    ep = _setup()[1][0]
    obs = {"point_cloud": ep.clouds[5], "agent_pos": np.append(ep.actions[4], -1.0), "goal": ep.clouds[-1]}
    for canonical, equivariant in ((True, True), (False, False)):
        cfg, episodes, normalizer, model = _setup(f"policy.canonical_rotation={canonical}")
        policy = PinchBotPolicy(model, normalizer, seed=3)
        chunk = policy.predict_chunk(obs)
        for angle in (37.0, -123.0):
            turned = {k: rotate_cloud_np(obs[k], angle) for k in ("point_cloud", "goal")}
            policy.reset(seed=3)
            other = policy.predict_chunk(dict(turned, agent_pos=rotate_actions(obs["agent_pos"], angle)))
            expected = rotate_actions(chunk, angle)
            # x, y, z, Rx, Ry, d, gamma; Rz too where the rotation keeps it out of the wrist window's gap
            same = np.allclose(other[:, [0, 1, 2, 3, 4, 6, 7]], expected[:, [0, 1, 2, 3, 4, 6, 7]], atol=1e-4)
            assert same == equivariant
            if canonical:
                rz = np.isclose(other[:, 5], expected[:, 5], atol=1e-3)
                assert rz.mean() > 0.5
            policy.reset(seed=3)


@pytest.mark.parametrize("frame", ["polar", "polar-step"])
def test_a_steered_policy_decodes_the_noise_the_base_would_draw_into_the_bases_own_chunk(frame):
    # The steering actor's latent action is the initial noise: decoding the noise the base policy's
    # generator draws must give the base's chunk, phi steps and canonical rotation included.
    cfg, episodes, _, model = _setup(f"policy.action_frame={frame}", "policy.canonical_rotation=true")
    normalizer = Normalizer.fit(episodes, cfg.sampler.rotation_step_deg, action_frame=frame)
    base = PinchBotPolicy(model, normalizer, seed=3)
    ep = episodes[0]
    obs = {"point_cloud": ep.clouds[5], "agent_pos": np.append(ep.actions[4], -1.0), "goal": ep.clouds[-1]}
    chunk = base.predict_chunk(obs)
    noise = torch.randn(1, base.horizon, 8, generator=torch.Generator().manual_seed(3))
    steered = steered_from_base(base, None, max_sigma=10.0)
    action = (noise / 10.0).reshape(-1).numpy()
    decoded = steered.decode(steered.observe(obs), action, obs)
    metres, degrees = [0, 1, 2, 6], [3, 4, 5]  # float32 noise through float32 layers: 1e-6 m, 1e-3 deg
    np.testing.assert_allclose(decoded[:, metres], chunk[:, metres], rtol=0, atol=1e-6)
    np.testing.assert_allclose(decoded[:, degrees], chunk[:, degrees], rtol=0, atol=1e-3)


def _ring_setup(*overrides):
    cfg, episodes, _, model = _setup(
        "policy.action_frame=polar-step", "policy.ring_direction=true", *overrides
    )
    normalizer = Normalizer.fit(episodes, cfg.sampler.rotation_step_deg, action_frame="polar-step")
    return cfg, episodes, normalizer, model


def _phi(a):
    return polar_angle_deg(np.asarray(a)[..., 0], np.asarray(a)[..., 1])


def test_ring_direction_counts_each_samples_phi_steps_the_way_its_last_step_went():
    cfg, episodes, normalizer, model = _ring_setup()
    plain = TrainingSampler(episodes, normalizer, cfg.sampler)
    ring = TrainingSampler(episodes, normalizer, cfg.sampler, ring_direction=True)
    idx = torch.arange(len(ring))
    angles = torch.linspace(-170.0, 170.0, len(ring))  # the direction does not turn with the scene
    ours, theirs = ring.get_batch(idx, angles), plain.get_batch(idx, angles)
    expected = []
    for i in idx.tolist():
        e, t = ring.episode_and_step(i)
        acts = episodes[e].actions
        prev = acts[t - 1] if t > 0 else HOME_ACTION
        before = acts[t - 2] if t > 1 else HOME_ACTION
        step = (_phi(prev) - _phi(before) + 180.0) % 360.0 - 180.0
        expected.append(-1.0 if step < 0 else 1.0)
    expected = torch.tensor(expected)
    assert 0 < (expected < 0).sum() < len(expected)  # the synthetic episodes go both ways
    torch.testing.assert_close(ours["direction"][:, 0], expected)
    torch.testing.assert_close(ours["action"][..., 1], theirs["action"][..., 1] * expected[:, None])
    for key in ("state", "goal", "prev_action"):
        torch.testing.assert_close(ours[key], theirs[key])
    torch.testing.assert_close(
        ours["action"][..., [0, 2, 3, 4, 5, 6, 7]], theirs["action"][..., [0, 2, 3, 4, 5, 6, 7]]
    )
    with torch.no_grad():  # the direction is the condition's last entry
        cond = model.condition(ours)
    assert cond.shape == (len(ring), model.cond_dim) == (len(ring), 2 * cfg.policy.embed_dim + 8 + 1)
    torch.testing.assert_close(cond[:, -1], expected)
    chunk = np.random.default_rng(0).uniform(-1, 1, (3, 16, 8))
    prev, direction = episodes[0].actions[:3], np.array([1.0, -1.0, -1.0])
    back = normalizer.normalize_chunk(normalizer.unnormalize_chunk(chunk, prev, direction), prev, direction)
    np.testing.assert_allclose(back[..., :2], chunk[..., :2], atol=1e-9)
    with pytest.raises(ValueError, match="ring_direction needs policy.action_frame: polar-step"):
        load_config(TrainConfig, None, TINY + ["policy.ring_direction=true", "policy.action_frame=polar"])
    with pytest.raises(ValueError, match="ring_direction needs the polar-step action frame"):
        TrainingSampler(episodes, Normalizer.fit(episodes, 2.0), cfg.sampler, ring_direction=True)


def test_a_ring_direction_policy_takes_the_direction_from_the_previous_action_it_was_shown():
    cfg, episodes, normalizer, model = _ring_setup()
    policy = steered_from_base(PinchBotPolicy(model, normalizer, seed=3), None, max_sigma=10.0)
    acts = episodes[1].actions
    # two earlier actions from which the step to action 4 goes one way and the other
    ahead, behind = (np.append(rotate_actions(acts[4], a), -1.0) for a in (-30.0, 30.0))
    obs = {
        "point_cloud": episodes[1].clouds[5],
        "agent_pos": np.append(acts[4], -1.0),
        "goal": episodes[1].clouds[-1],
    }
    home_way = 1.0 if (_phi(acts[4]) - _phi(HOME_ACTION) + 180.0) % 360.0 - 180.0 >= 0 else -1.0
    action = np.random.default_rng(1).uniform(-1, 1, policy.action_dim)
    chunks = {}
    for name, before, way in (("first", None, home_way), ("ahead", ahead, 1.0), ("behind", behind, -1.0)):
        policy.reset(seed=3)
        if before is not None:
            policy.terminate(before, dict(obs, agent_pos=before))
        cond = policy.observe(obs)
        assert cond[-1] == way
        # the same network output, decoded the way this history says
        chunks[name] = policy.decode(np.append(cond[:-1], 1.0), action, obs)
    steps = {
        k: (np.diff(np.append(_phi(acts[4]), _phi(c))) + 180.0) % 360.0 - 180.0 for k, c in chunks.items()
    }
    np.testing.assert_allclose(steps["behind"], -steps["ahead"], atol=1e-6)
    np.testing.assert_allclose(chunks["behind"][:, [2, 3, 4, 6]], chunks["ahead"][:, [2, 3, 4, 6]], atol=1e-6)
    np.testing.assert_allclose(steps["first"], home_way * steps["ahead"], atol=1e-6)


@pytest.mark.parametrize("weighting", [True, False])
def test_subgoal_conditioning_is_previous_action_then_state_and_subgoals_weighted_by_0_9_power(weighting):
    cfg, episodes, normalizer, model = _setup(
        "sampler.conditioning=subgoal", f"policy.subgoal_weighting={weighting}"
    )
    batch = TrainingSampler(episodes, normalizer, cfg.sampler).get_batch([0, 7])
    e = cfg.policy.embed_dim
    n_clouds = (16 + 8) // 8  # N = (horizon + step) / step, counting the state
    with torch.no_grad():
        cond = model.condition(batch)
        assert cond.shape == (2, 8 + n_clouds * e)
        torch.testing.assert_close(cond[:, :8], batch["prev_action"])
        clouds = [batch["state"], batch["subgoals"][:, 0], batch["subgoals"][:, 1]]
        for i, cloud in enumerate(clouds):
            w = 0.9**i if weighting else 1.0
            torch.testing.assert_close(cond[:, 8 + i * e : 8 + (i + 1) * e], w * model.embed(cloud))


def test_select_action_hands_out_four_actions_of_a_chunk_then_replans():
    cfg, episodes, normalizer, model = _setup()
    policy = PinchBotPolicy(model, normalizer, seed=5)
    obs = _obs(episodes[0])
    chunk = policy.predict_chunk(obs)
    assert chunk.shape == (16, 8)
    policy.reset(seed=5)
    first = [policy.select_action(obs) for _ in range(4)]
    np.testing.assert_array_equal(np.stack(first), chunk[:4])
    fifth = policy.select_action(obs)  # the queue is empty: a new chunk with fresh noise
    assert not np.array_equal(fifth, chunk[4]) and not np.array_equal(fifth, chunk[0])
    assert fifth.shape == (8,)


def test_same_seed_gives_the_same_chunk_and_another_seed_another():
    cfg, episodes, normalizer, model = _setup()
    policy = PinchBotPolicy(model, normalizer, seed=1)
    obs = _obs(episodes[1], t=3)
    a = policy.predict_chunk(obs)
    policy.reset(seed=1)
    np.testing.assert_array_equal(a, policy.predict_chunk(obs))
    policy.reset(seed=2)
    assert not np.array_equal(a, policy.predict_chunk(obs))


def test_diffusion_samples_stay_in_the_clipped_normalised_range_for_ddpm_and_ddim():
    cfg, episodes, normalizer, model = _setup()
    batch = TrainingSampler(episodes, normalizer, cfg.sampler).get_batch([0, 1])
    cond = model.condition(batch)
    for name, steps in [("ddpm", 100), ("ddim", 10)]:
        pcfg = type(cfg.policy)(
            **{**cfg.policy.__dict__, "inference_scheduler": name, "num_inference_steps": steps}
        )
        scheduler = make_inference_scheduler(pcfg)
        assert len(scheduler.timesteps) == steps
        x = model.sample(cond, scheduler, torch.Generator().manual_seed(0))
        assert x.shape == (2, 16, 8) and x.abs().max() <= 1.0 + 1e-6


@pytest.mark.parametrize("prediction_type", ["epsilon", "sample"])
def test_the_loss_target_and_the_samplers_reading_follow_the_prediction_type(prediction_type):
    cfg, episodes, normalizer, model = _setup(f"policy.prediction_type={prediction_type}")
    batch = TrainingSampler(episodes, normalizer, cfg.sampler).get_batch([0, 1])
    action, cond = batch["action"], model.condition(batch)
    # The loss: the U-Net's output against the noise ("epsilon") or the clean chunk ("sample"),
    # at the noise and steps the generator draws.
    g = torch.Generator().manual_seed(3)
    noise = torch.randn(action.shape, generator=g)
    steps = torch.randint(0, cfg.policy.num_train_timesteps, (2,), generator=g)
    out = model.unet(model.noise_scheduler.add_noise(action, noise, steps), steps, cond)
    target = action if prediction_type == "sample" else noise
    with torch.no_grad():
        loss = model(batch, torch.Generator().manual_seed(3))
        assert torch.allclose(loss, torch.nn.functional.mse_loss(out, target))
        assert not torch.allclose(loss, torch.nn.functional.mse_loss(out, action + noise - target))
    # A U-Net that outputs a fixed chunk: read as the clean sample, DDIM lands on it whatever noise it
    # starts from; read as noise, it does not.
    chunk = action[:1]
    x = model.sample(cond[:1], generator=g, unet=lambda x, t, c: chunk)
    assert torch.allclose(x, chunk, atol=1e-5) == (prediction_type == "sample")


def test_large_observation_clouds_are_subsampled_deterministically_and_small_ones_rejected():
    cfg, episodes, normalizer, model = _setup(n_points=200)
    obs = _obs(episodes[0])
    a = PinchBotPolicy(model, normalizer, seed=0).predict_chunk(obs)
    b = PinchBotPolicy(model, normalizer, seed=0).predict_chunk(obs)
    np.testing.assert_array_equal(a, b)
    policy = PinchBotPolicy(model, normalizer, seed=0)
    with pytest.raises(ValueError, match="has 50 points.*n_points=64"):
        policy.predict_chunk({**obs, "point_cloud": obs["point_cloud"][:50]})


def test_observation_without_goal_or_subgoals_is_rejected_by_name():
    cfg, episodes, normalizer, model = _setup()
    policy = PinchBotPolicy(model, normalizer)
    obs = _obs(episodes[0])
    with pytest.raises(ValueError, match="missing 'goal'"):
        policy.select_action({k: v for k, v in obs.items() if k != "goal"})
    with pytest.raises(ValueError, match="agent_pos"):
        policy.select_action({**obs, "agent_pos": np.zeros(3)})
    cfg, episodes, normalizer, model = _setup("sampler.conditioning=subgoal")
    policy = PinchBotPolicy(model, normalizer)
    with pytest.raises(ValueError, match="missing 'subgoals'"):
        policy.select_action(obs)
    with pytest.raises(ValueError, match=r"subgoals must have shape \(2, N, 3\)"):
        policy.select_action({**obs, "subgoals": episodes[0].clouds[:3]})
    assert policy.predict_chunk(_obs(episodes[0], subgoals=True)).shape == (16, 8)


def test_embed_maps_metre_clouds_to_one_embedding_each():
    cfg, episodes, normalizer, model = _setup()
    policy = PinchBotPolicy(model, normalizer)
    emb = policy.embed(episodes[0].clouds[:5], batch_size=2)
    assert emb.shape == (5, cfg.policy.embed_dim) and emb.dtype == np.float32
    np.testing.assert_allclose(emb[3], policy.embed(episodes[0].clouds[3:4])[0], rtol=1e-5, atol=1e-6)


def test_several_samples_per_replanning_execute_their_medoid_or_their_mean():
    from pinchbot.policy.policy import reduce_samples

    cfg, episodes, normalizer, model = _setup()
    obs = _obs(episodes[0], t=2)
    batch = PinchBotPolicy(model, normalizer, seed=7)._observation_batch(obs)  # (the seed picks points)
    g = torch.Generator().manual_seed(7)
    with torch.no_grad():  # the 5 chunks a samples=5 policy with seed 7 draws in one batch
        chunks = model.sample(model.condition(batch).expand(5, -1), make_inference_scheduler(cfg.policy), g)
    head = chunks[:, :4].reshape(5, -1)
    medoid = int(torch.cdist(head, head).sum(dim=1).argmin())
    prev = np.asarray(HOME_ACTION, dtype=np.float64)[:7]
    for how, expected in (("medoid", chunks[medoid]), ("mean", chunks.mean(dim=0))):
        cfg5, *_ = _setup("policy.samples=5", f"policy.sample_reduce={how}")
        model.cfg = cfg5.policy  # same weights, the inference settings of cfg5
        got = PinchBotPolicy(model, normalizer, seed=7).predict_chunk(obs)
        np.testing.assert_allclose(
            got, normalizer.unnormalize_chunk(expected.double().numpy(), prev), atol=1e-6
        )
    assert torch.equal(reduce_samples(chunks[:1], 4), chunks[0])  # one sample: itself
    # The medoid is the central sample: an outlier chunk is never picked.
    far = torch.cat([chunks, chunks[:1] + 10.0])
    assert not torch.equal(reduce_samples(far, 4), far[-1])
    with pytest.raises(ValueError, match="policy.samples must be a positive integer"):
        _setup("policy.samples=0")
    with pytest.raises(ValueError, match="policy.sample_reduce must be one of"):
        _setup("policy.sample_reduce=median")
