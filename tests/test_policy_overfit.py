"""Overfitting two simulator demonstrations: the policy can represent the demonstrated chunks and gamma.

The demonstrations come from the scripted demonstrator with its hand noise switched off (noise-free
pinches: the chunks are the demonstrator's plan, not memorised jitter), two different goals, no
rotation augmentation. Errors are in normalised action units (each dimension in [-1, 1]).
The policies see actions in the radial frame (``pinchbot.frames.to_action_frame``), where these
chunks are continuous: in the world frame a ring of pinches crosses the Rz window's edge (e.g. -87 ->
207 deg in one step) and in the polar frame the polar angle's +-180 deg seam, jumps in the target
that a small diffusion model smooths over (normalised errors of 0.2-0.6 at those states).

These are the suite's longest tests (about 1, 0.5 and 4.5 minutes on a busy 2-core CPU).
"""

import numpy as np
import pytest

from pinchbot.config import load_config
from pinchbot.data.sampler import TrainingSampler
from pinchbot.frames import HOME_ACTION
from pinchbot.policy.loading import load_policy
from pinchbot.policy.train import TrainConfig, train_policy

N_POINTS = 96
BASE = [
    f"sampler.n_points={N_POINTS}",
    "sampler.rotation_step_deg=0",
    "policy.action_frame=radial",
    "policy.encoder.preset=small",
    "policy.unet_preset=small",
    "policy.embed_dim=64",
    "policy.head_hidden=[128,128]",
    "policy.inference_scheduler=ddim",
    "policy.num_inference_steps=10",
    "train.device=cpu",
    "train.warmup_steps=20",
    "train.weight_decay=0.0",
    "train.log_every=50",
]


@pytest.fixture(scope="module")
def demos():
    from pinchbot.sim.demonstrator import DemonstratorConfig, demonstrate

    quiet = DemonstratorConfig(pos_noise_m=0.0, angle_noise_deg=0.0, d_noise_m=0.0)
    return [
        demonstrate(height_m=h, diameter_m=d, seed=s, n_points=N_POINTS, config=quiet)
        for s, h, d in [(0, 0.05, 0.08), (1, 0.07, 0.11)]
    ]


def _train(tmp_path, demos, *overrides):
    cfg = load_config(TrainConfig, None, BASE + list(overrides))
    run = train_policy(cfg, demos, tmp_path / "run", progress=False)
    return cfg, load_policy(run, seed=0)


def _obs(ep, t):
    prev = HOME_ACTION if t == 0 else np.append(ep.actions[t - 1], -1.0)
    return {"point_cloud": ep.clouds[t], "agent_pos": prev, "goal": ep.clouds[-1]}


def _chunk_errors(cfg, policy, demos, states):
    """Mean |predicted - demonstrated| per chunk (normalised) for the first ``states`` states per demo."""
    sampler = TrainingSampler(demos, policy.normalizer, cfg.sampler)
    errors = []
    for k, ep in enumerate(demos):
        for t in range(states):
            index = sum(d.length for d in demos[:k]) + t
            target = sampler.get_batch([index])["action"][0].numpy()
            pred = policy.normalizer.normalize_action(policy.predict_chunk(_obs(ep, t)))
            errors.append(float(np.abs(pred - target).mean()))
    return np.array(errors)


def test_regression_policy_overfits_two_demonstrations_and_emits_binary_gamma(tmp_path, demos):
    cfg, policy = _train(
        tmp_path,
        demos,
        "policy.objective=regression",
        "train.steps=1500",
        "train.batch_size=16",
        # 2e-3 can collapse this tiny encoder (constant cloud embeddings: the chunks are then read off
        # the previous action alone, and both demonstrations' first states get the same chunk).
        "train.lr=0.001",
        "train.checkpoint_every=500",
    )
    errors = _chunk_errors(cfg, policy, demos, states=3)
    assert errors.max() < 0.1, errors
    for ep in demos:  # binary guidance: -1 while working; the stop token (+1) fills the chunk at the end
        assert policy.predict_chunk(_obs(ep, 0))[:, 7].max() < -0.8
        assert policy.predict_chunk(_obs(ep, ep.length - 1))[:, 7].mean() > 0.5


def test_progress_guidance_gamma_increases_along_a_demonstration(tmp_path, demos):
    cfg, policy = _train(
        tmp_path,
        demos,
        "sampler.guidance=progress",
        "policy.objective=regression",
        "train.steps=600",
        "train.batch_size=16",
        "train.lr=0.002",
        "train.checkpoint_every=600",
    )
    for ep in demos:
        ts = np.arange(0, ep.length, 3)
        gamma = np.array([policy.predict_chunk(_obs(ep, t))[0, 7] for t in ts])
        target = np.linspace(-1.0, 1.0, ep.length)[ts]
        assert np.corrcoef(gamma, target)[0, 1] > 0.95, gamma
        assert np.abs(gamma - target).mean() < 0.2, (gamma, target)
        assert gamma[-1] - gamma[0] > 1.2  # progress rises from about -1 towards +1


def test_small_diffusion_policy_overfits_two_demonstrations(tmp_path, demos):
    cfg, policy = _train(
        tmp_path,
        demos,
        "policy.objective=diffusion",
        "train.steps=4000",
        "train.batch_size=32",
        "train.lr=0.001",
        "train.checkpoint_every=1000",
    )
    errors = _chunk_errors(cfg, policy, demos, states=3)
    assert errors.max() < 0.1, errors
