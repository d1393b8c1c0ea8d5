# Reconstruction pre-training sized for a 2-core CPU (about 2 minutes; `pinchbot demo` uses it).
#   pinchbot pretrain --config pretrain-cpu-small --encoder pointbert --out runs/pretrain-pointbert
encoder:
  name: pointnet
  preset: small
data: builtin:n=512,clay=0.25
steps: 300
batch_size: 16
lr: 0.001
warmup_steps: 30
n_points: 1024
decoder_points: 512
decoder_hidden: 512
eval_shapes: 32
checkpoint_every: 100
log_every: 10
