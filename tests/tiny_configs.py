"""Shared test sizes: the smallest policy that trains, saves and predicts in a second (not a test module)."""

# Overrides of a TrainConfig: 48 points, a one-layer small encoder, a three-level U-Net, 4-sample batches.
TINY_POLICY = [
    "sampler.n_points=48",
    "policy.encoder.preset=small",
    "policy.encoder.depth=1",
    "policy.unet_preset=small",
    "policy.down_dims=[16,32,64]",
    "policy.embed_dim=32",
    "policy.head_hidden=[64,64]",
    "train.batch_size=4",
    "train.warmup_steps=1",
    "train.device=cpu",
    "train.log_every=1",
]

# A few steps of a small PointNet policy that runs closed-loop on 512-point clouds (DDIM-4): what the
# evaluation and robot tests drive through the simulator.
CLOSED_LOOP_POLICY = [
    "train.steps=4",
    "train.batch_size=4",
    "train.warmup_steps=1",
    "train.device=cpu",
    "policy.encoder.name=pointnet",
    "policy.encoder.preset=small",
    "policy.unet_preset=small",
    "policy.inference_scheduler=ddim",
    "policy.num_inference_steps=4",
    "sampler.n_points=512",
]

# The overfit recipe (tests/test_policy_overfit.py, trained to convergence by
# benchmarks/overfit_policy.py): a small policy on two noise-free demonstrations, 96 points, no rotation
# augmentation, radial action frame, DDIM-10.
OVERFIT_POINTS = 96
OVERFIT_POLICY = [
    f"sampler.n_points={OVERFIT_POINTS}",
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


def overfit_demonstrations():
    """Two noise-free demonstrator runs (seed, height, goal): (0, 5 cm, 8 cm) and (1, 7 cm, 11 cm)."""
    from pinchbot.sim.demonstrator import DemonstratorConfig, demonstrate

    quiet = DemonstratorConfig(pos_noise_m=0.0, angle_noise_deg=0.0, d_noise_m=0.0)
    return [
        demonstrate(height_m=h, diameter_m=d, seed=s, n_points=OVERFIT_POINTS, config=quiet)
        for s, h, d in [(0, 0.05, 0.08), (1, 0.07, 0.11)]
    ]


def tiny_oracle_run(root):
    """A few-step PointNet policy (``CLOSED_LOOP_POLICY``) trained in ``root / "run"`` on a two-episode
    synthetic oracle store ``root / "demos.zarr"`` (its run.json names the store)."""
    from pinchbot.config import load_config
    from pinchbot.data.store_writer import write_episodes
    from pinchbot.data.synthetic import synthetic_episode
    from pinchbot.policy.train import TrainConfig, train_policy

    store = root / "demos.zarr"
    write_episodes(store, [synthetic_episode(6, 512, seed=s, diameter_m=d) for s, d in [(0, 0.08), (1, 0.1)]])
    cfg = load_config(TrainConfig, None, CLOSED_LOOP_POLICY)
    return train_policy(cfg, str(store), root / "run", progress=False)
