# Reconstruction pre-training at the paper's encoder sizes (meant for a GPU; ShapeNet55 if you have it).
#   pinchbot pretrain --config pretrain-paper --encoder pointbert --data /data/ShapeNet55-34 --out runs/pb
encoder:
  name: pointbert
  preset: paper
data: builtin:n=4096,clay=0.25
steps: 20000
batch_size: 32
lr: 0.0005
weight_decay: 0.05
warmup_steps: 1000
n_points: 2048
decoder_points: 1024
decoder_hidden: 1024
eval_shapes: 128
eval_every: 2000
checkpoint_every: 500
log_every: 50
