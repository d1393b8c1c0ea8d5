"""Latent-noise steering (DSRL) of a trained diffusion policy: the RL side (env wrapper, SAC, CLI).

The steered policy's run-time side is :mod:`pinchbot.policy.steered`; this folder needs the ``rl``
extra (``pip install 'pinchbot[rl]'``, Stable-Baselines3).
"""
