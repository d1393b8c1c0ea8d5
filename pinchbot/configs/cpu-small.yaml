# PinchBot for a 2-core CPU: small DP3 PointNet + small U-Net (32, 64, 128), 512 points,
# DDIM with 10 steps at inference (fast replanning). Trains to a usable policy on ~20 demonstrations
# in minutes (`pinchbot demo` uses it). Differences from `paper`, and why: a higher learning rate
# (5e-4) and short warm-up (200 steps) because the run is ~100x shorter; batch 16 keeps a step cheap on 2 cores;
# and the polar action frame (x, y, Rz seen as radius, polar angle and Rz relative to the radial pinch:
# rotation-invariant under the augmentation). With the paper's world frame a policy this small, trained
# this briefly, pinches inside the bowl and misaligns its fingers with the wall (pinchbot/frames.py).
sampler:
  horizon: 16
  subgoal_step: 8
  guidance: binary          # binary | progress (task-progress guidance)
  conditioning: goal        # goal | subgoal
  rotation_step_deg: 2.0
  n_points: 512
policy:
  objective: diffusion      # diffusion | regression (ablation)
  encoder:
    name: pointnet          # pointnet (DP3) | pointbert
    preset: small
  pretrained: null
  freeze_encoder: false
  embed_dim: 512
  head_hidden: [1024, 512]
  unet_preset: small
  subgoal_weighting: true
  subgoal_discount: 0.9
  n_action_steps: 4
  action_frame: polar       # world (the paper's) | radial | polar
  num_train_timesteps: 100
  beta_schedule: squaredcos_cap_v2
  inference_scheduler: ddim
  num_inference_steps: 10
train:
  steps: 3000
  batch_size: 16
  lr: 5.0e-4
  weight_decay: 1.0e-6
  lr_scheduler: cosine
  warmup_steps: 200
  ema_power: 0.75
  ema_max_decay: 0.9999
  checkpoint_every: 500
  log_every: 25
  seed: 0
  device: auto
