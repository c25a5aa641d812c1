seed: 7
steps: 400
batch: 4
iters: 4
gamma: 0.8
conf_weight: 1.0
lr: 0.0001
weight_decay: 0.0001
warmup: 20
final_lr_fraction: 0.1
clip_norm: 1.0
log_every: 10
val_every: 100
val_pairs: 16
checkpoint_every_s: 120.0
name: small
net:
  encoder_dims:
  - 24
  - 32
  - 48
  feature_dim: 64
  hidden_dim: 48
  context_dim: 32
  corr_levels: 4
  corr_radius: 3
  motion_dim: 48
  head_dim: 48
  norm: instance
data:
  source: bank
  height: 96
  width: 320
  stereo_fraction: 0.4
  presets:
  - clear
  - light_rain
  - heavy_rain
  - night_rain
  preset_weights:
  - 0.35
  - 0.2
  - 0.3
  - 0.15
  max_disparity: 40.0
  max_motion: 24.0
  max_objects: 4
  step_fraction_min: 0.5
  synth_fraction: 1.0
  bank: runs/bank96
  bank_max_gap: 4
  bank_val_clips: 40
  warm_fraction: 0.5
  warm_scale:
  - 0.3
  - 1.9
  near_fraction: 0.25
  near_scale: 0.1
  near_sigma: 0.05
  real_bank: runs/real192
  real_fraction: 0.6
  still_fraction: 0.0
  still_motion:
  - 3.0
  - 10.0
ba:
  weight: 1.0
  windows: 1
  frames: 4
  radius: 2
  max_stride: 2
  iters: 3
  ba_iters: 2
  loss_weights:
  - 10.0
  - 0.01
  - 0.05
  photo_weights:
  - 0.0
  - 0.0
  - 0.0
  - 0.0
  speed_scale:
  - 0.6
  - 1.4
  trans_sigma: 0.1
  rot_sigma: 0.01
  val_windows: 8
  val_pose_weight: 10.0
