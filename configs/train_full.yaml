# Larger correspondence network for one GPU (DROID-like widths, full 96x320 clips, more iterations).
# jaxloc train --config configs/train_full.yaml --out runs/full   (add --resume to continue)
name: full
seed: 0
steps: 100000
batch: 16
iters: 8
gamma: 0.85
conf_weight: 1.0
lr: 3.0e-4
weight_decay: 1.0e-4
warmup: 1000
final_lr_fraction: 0.02
clip_norm: 1.0
log_every: 50
val_every: 2000
val_pairs: 64
checkpoint_every_s: 600
net:
  encoder_dims: [64, 96, 128]
  feature_dim: 128
  hidden_dim: 128
  context_dim: 128
  corr_levels: 4
  corr_radius: 3
  motion_dim: 128
  head_dim: 128
  norm: instance
data:
  source: pairs
  height: 96
  width: 320
  stereo_fraction: 0.5
  presets: [clear, light_rain, heavy_rain, night_rain]
  preset_weights: [0.35, 0.2, 0.3, 0.15]
  max_disparity: 48.0
  max_motion: 32.0
  max_objects: 5
  step_fraction_min: 0.5
