# PinchBot at the paper's sizes (reference training code, docs/conventions.md [method]):
# PointBERT (12 layers, width 384, 64 groups of 32 points) + 3-layer head to 512,
# conditional U-Net (256, 512, 1024), 2048 points, horizon 16, 4 executed actions,
# DDPM 100 steps (squaredcos_cap_v2, epsilon, clipped), AdamW 1e-4 / 1e-6, cosine with 500 warm-up
# steps, EMA power 0.75, batch 8, 1500 epochs of one sample per (demonstration, 2-degree rotation).
# The paper fine-tunes pre-trained encoders: add policy.pretrained=PRETRAIN_DIR (pinchbot pretrain --out).
sampler:
  horizon: 16
  subgoal_step: 8
  guidance: binary          # binary | progress (task-progress guidance)
  conditioning: goal        # goal | subgoal
  rotation_step_deg: 2.0
  n_points: 2048
policy:
  objective: diffusion      # diffusion | regression (ablation)
  encoder:
    name: pointbert         # pointbert | pointnet (DP3)
    preset: paper
  pretrained: null
  freeze_encoder: false
  embed_dim: 512
  head_hidden: [1024, 512]
  unet_preset: paper
  subgoal_weighting: true
  subgoal_discount: 0.9
  n_action_steps: 4
  action_frame: world       # world (the paper's) | radial | polar
  num_train_timesteps: 100
  beta_schedule: squaredcos_cap_v2
  inference_scheduler: ddpm
  num_inference_steps: 100
train:
  epochs: 1500
  batch_size: 8
  lr: 1.0e-4
  weight_decay: 1.0e-6
  lr_scheduler: cosine
  warmup_steps: 500
  ema_power: 0.75
  ema_max_decay: 0.9999
  checkpoint_every: 5000
  log_every: 50
  seed: 0
  device: auto
