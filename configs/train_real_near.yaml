# The shipped real-video fine-tune (train_real_ms.yaml) continued with a quarter of the
# pairs started near the answer: the block-mean ground truth within 1 -/+ 0.1 plus
# 0.05 cells of noise per block (data.near_fraction), the VO's own case (tracking from a
# constant-velocity prediction, window edges from fitted poses); the wide warm starts
# alone are never within half a cell of the answer (eval/diagnose_flow.py's "warm"
# columns measure the network from such a start). Same banks as train_real_ms.yaml;
# kitti_clip (the evaluation clip) is never in it. 2 CPU cores (~16 min):
#   .venv/bin/python train/render_bank.py runs/bank96 --clips 400 --seed 1            (~4 min)
#   .venv/bin/python train/make_real_bank.py runs/real192 ../shared/data/kitti_raw_0926_0001 ../shared/data/kitti_raw_0926_extract --height 192 --width 640 --static-tol 2.0   (~6 min)
#   jaxloc train --config configs/train_real_near.yaml --out runs/real_near --init-from jaxloc/net/weights/real_ms.eqx
#   (add --resume to continue)
name: small
seed: 7
steps: 400
batch: 4
iters: 4
gamma: 0.8
conf_weight: 1.0
lr: 1.0e-4
weight_decay: 1.0e-4
warmup: 20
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
  near_fraction: 0.25
  near_scale: 0.1
  near_sigma: 0.05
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
  speed_scale: [0.6, 1.4]
  trans_sigma: 0.1
  rot_sigma: 0.01
  val_windows: 8
  val_pose_weight: 10.0
