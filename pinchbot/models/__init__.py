"""Networks: point-cloud encoders, the MLP head, the U-Net, and reconstruction pre-training.

* ``encoders.py``  EncoderConfig (presets "paper" / "small"), build_encoder, ProjectionHead,
  save_encoder / load_pretrained_encoder.
* ``pointnet.py``  DP3 PointNet (PointNetEncoderXYZ with LayerNorm), 1024-wide.
* ``pointbert.py`` PointBERT: FPS + kNN grouping, mini-PointNet tokens, transformer, 768-wide.
* ``decoder.py``, ``chamfer.py``  reconstruction decoder and the batched Chamfer loss.
* ``corpus.py``, ``sources.py``   built-in shapes, ShapeNet55 / mesh folders, scaling to the stage.
* ``pretrain.py`` PretrainConfig, pretrain (``pinchbot pretrain``, on the shared run skeleton of
  ``pinchbot.utils.training``), evaluate_pretrained.
* ``unet.py``      the conditional 1D U-Net of the diffusion policy.
"""
