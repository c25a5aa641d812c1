# The doubled-resolution real fine-tune (configs/train_real_ms.yaml) with the label-free
# losses of each BA solution added (jaxloc/net/_photo.py): SSIM + L1 with the minimum over
# source frames and auto-masking, left-right photometric consistency on the stereo edge,
# edge-aware smoothness, and the confidence's c*e - lambda*log(c). They reach the pixels the
# teachers left without depth (half of them) and rain the teachers never saw. Weights: the
# photometric error of a window is ~0.05-0.1, so 20 makes each of the two terms ~1-2 beside
# a flow loss of ~5 and a BA loss of ~15 per step. 2 CPU cores, banks as in train_real_ms.yaml:
#   jaxloc train --config configs/train_real_photo.yaml --out runs/real_photo --init-from train/checkpoints/real_ms/best.eqx
name: small
seed: 3
steps: 400
batch: 4
iters: 4
gamma: 0.8
conf_weight: 1.0
lr: 1.0e-4
weight_decay: 1.0e-4
warmup: 10
final_lr_fraction: 0.1
clip_norm: 1.0
log_every: 10
val_every: 100
val_pairs: 16
checkpoint_every_s: 120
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
  source: bank
  bank: runs/bank96
  bank_max_gap: 4
  bank_val_clips: 40
  real_bank: runs/real192
  real_fraction: 0.6
  synth_fraction: 1.0
  warm_fraction: 0.5
  warm_scale: [0.3, 1.9]
  height: 96
  width: 320
  stereo_fraction: 0.4
  presets: [clear, light_rain, heavy_rain, night_rain]
  preset_weights: [0.35, 0.2, 0.3, 0.15]
  max_disparity: 40.0
  max_motion: 24.0
  max_objects: 4
  step_fraction_min: 0.5
ba:
  weight: 1.0
  windows: 1
  frames: 4
  radius: 2
  max_stride: 2
  iters: 3
  ba_iters: 2
  loss_weights: [10.0, 0.01, 0.05]
  photo_weights: [20.0, 20.0, 0.02, 2.0]
  speed_scale: [0.6, 1.4]
  trans_sigma: 0.1
  rot_sigma: 0.01
  val_windows: 8
  val_pose_weight: 10.0
