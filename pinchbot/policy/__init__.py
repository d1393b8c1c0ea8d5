"""The PinchBot policy (paper Sec. IV): goal- / sub-goal-conditioned diffusion over point-cloud embeddings,
binary or task-progress guidance, and the regression baseline; all variants are config values.

* ``config.PolicyConfig``: network, objective, inference (DDPM / DDIM) settings;
* ``modeling.PolicyModel``: shared encoder + head + conditional U-Net, the objectives, sampling;
* ``policy.PinchBotPolicy``: run time (``reset``, ``select_action``, ``predict_chunk``, ``embed``);
* ``train.TrainConfig`` / ``train.train_policy``: the training loop (``pinchbot train``);
* ``loading.load_policy`` (also ``pinchbot.load_policy``): a ready policy from a run directory.
"""
