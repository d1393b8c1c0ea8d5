"""Overfitting two simulator demonstrations: the policy can represent the demonstrated chunks and gamma.

The demonstrations come from the scripted demonstrator with its hand noise switched off (noise-free
pinches: the chunks are the demonstrator's plan, not memorised jitter), two different goals, no
rotation augmentation (tests/tiny_configs.py: OVERFIT_POLICY). Errors are in normalised action units
(each dimension in [-1, 1]; ``pinchbot.policy.diagnostics.chunk_errors``).
The policies see actions in the radial frame (``pinchbot.frames.to_action_frame``), where these
chunks are continuous: in the world frame a ring of pinches crosses the Rz window's edge (e.g. -87 ->
207 deg in one step) and in the polar frame the polar angle's +-180 deg seam, jumps in the target
that a small diffusion model smooths over (normalised errors of 0.2-0.6 at those states).

The diffusion policy needs thousands of steps to fit the chunks to 0.1 (``benchmarks/overfit_policy.py``
trains it to convergence, about 4 minutes); here it trains 400 steps with the clean-chunk objective and
must have more than halved the error of the untrained network.
"""

import numpy as np
import pytest
from tiny_configs import OVERFIT_POLICY, overfit_demonstrations

from pinchbot.config import load_config
from pinchbot.policy.diagnostics import chunk_errors, demonstration_observation
from pinchbot.policy.loading import load_policy
from pinchbot.policy.train import TrainConfig, train_policy


@pytest.fixture(scope="module")
def demos():
    return overfit_demonstrations()


def _train(path, demos, *overrides):
    cfg = load_config(TrainConfig, None, OVERFIT_POLICY + list(overrides))
    run = train_policy(cfg, demos, path, progress=False)
    return cfg, load_policy(run, seed=0)


def test_regression_policy_overfits_two_demonstrations_and_emits_binary_gamma(tmp_path, demos):
    cfg, policy = _train(
        tmp_path / "run",
        demos,
        "policy.objective=regression",
        "train.steps=800",
        "train.batch_size=16",
        # 2e-3 can collapse this tiny encoder (constant cloud embeddings: the chunks are then read off
        # the previous action alone, and both demonstrations' first states get the same chunk).
        "train.lr=0.001",
        "train.checkpoint_every=500",
    )
    errors = chunk_errors(policy, demos, cfg.sampler, states=3)
    assert errors.max() < 0.1, errors
    for ep in demos:  # binary guidance: -1 while working; the stop token (+1) fills the chunk at the end
        assert policy.predict_chunk(demonstration_observation(ep, 0))[:, 7].max() < -0.8
        assert policy.predict_chunk(demonstration_observation(ep, ep.length - 1))[:, 7].mean() > 0.5


def test_progress_guidance_gamma_increases_along_a_demonstration(tmp_path, demos):
    cfg, policy = _train(
        tmp_path / "run",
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
        gamma = np.array([policy.predict_chunk(demonstration_observation(ep, t))[0, 7] for t in ts])
        target = np.linspace(-1.0, 1.0, ep.length)[ts]
        assert np.corrcoef(gamma, target)[0, 1] > 0.95, gamma
        assert np.abs(gamma - target).mean() < 0.2, (gamma, target)
        assert gamma[-1] - gamma[0] > 1.2  # progress rises from about -1 towards +1


def test_diffusion_training_more_than_halves_the_chunk_error_of_the_untrained_network(tmp_path, demos):
    # The recipe's clean-chunk objective (policy.prediction_type=sample): 400 steps bring the error to
    # ~0.36 of the untrained network's, where the noise objective needs ~1000 steps for 0.5.
    diffusion = ["policy.objective=diffusion", "policy.prediction_type=sample", "train.batch_size=32"]
    diffusion += ["train.lr=0.002", "train.warmup_steps=1"]
    _, untrained = _train(tmp_path / "untrained", demos, *diffusion, "train.steps=1")
    cfg, trained = _train(tmp_path / "trained", demos, *diffusion, "train.steps=400")
    before = chunk_errors(untrained, demos, cfg.sampler, states=3)
    after = chunk_errors(trained, demos, cfg.sampler, states=3)
    assert before.min() > 0.5, before  # an untrained network's chunks are far off
    assert after.mean() < 0.5 * before.mean(), (before, after)
