# Small correspondence network, trained on 2 CPU cores. Trained on 64x192 pairs (the network is
# fully convolutional; it runs at 96x320 and larger) to fit the CPU budget; ~0.6 s/step idle.
# jaxloc train --config configs/train_small.yaml --out runs/small   (add --resume to continue)
name: small
seed: 0
steps: 3000
batch: 4
iters: 4
gamma: 0.8
conf_weight: 1.0
lr: 5.0e-4
weight_decay: 1.0e-4
warmup: 100
final_lr_fraction: 0.05
clip_norm: 1.0
log_every: 10
val_every: 200
val_pairs: 16
checkpoint_every_s: 180
net:
  encoder_dims: [24, 32, 48]
  feature_dim: 64
  hidden_dim: 48
  context_dim: 32
  corr_levels: 4
  corr_radius: 3
  motion_dim: 48
  head_dim: 48
  norm: instance
data:
  source: pairs
  height: 64
  width: 192
  stereo_fraction: 0.5
  presets: [clear, light_rain, heavy_rain, night_rain]
  preset_weights: [0.4, 0.2, 0.25, 0.15]
  max_disparity: 32.0
  max_motion: 20.0
  max_objects: 4
  step_fraction_min: 0.5
