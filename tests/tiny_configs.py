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
