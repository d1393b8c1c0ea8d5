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
