# The paper's setup of configs/mds_cgrp_h.yaml: a new keyframe starts where DROID-SLAM starts it
# (the previous keyframe's pose and mean inverse depth), and with the GRP on, every
# keyframe starts from the anticipated pose (the route at turns, constant velocity
# elsewhere), which is what the paper's GRP replaced DROID's initialisation with.
# MDS+CGRP+H: conservative GRP (the predicted displacement from the previous keyframe
# is halved, cgrp_factor 0.5) plus the keyframe heuristics (confidence-scaled threshold,
# low-confidence mode, rest, 0.25 s max gap, infeasible-turn replacement).
name: MDS+CGRP+H
source: learned
height: 96
width: 320
chunk: 32
frontend:
  buffer_size: 8
  edge_radius: 2
  update_iters: 3
  ba_steps: 2
  track_iters: 3
  track_ba_steps: 3
  track_rounds: 2
  cull_threshold: 2.4
  flow_ref_width: 640
  prediction_init: always
  keyframe_init: previous_keyframe
grp:
  enabled: true
  conservative: true
  cgrp_factor: 0.5
  curvature_threshold: 0.05
  curvature_baseline_m: 8.0  # curvature over >= 8 m of keyframes (see GrpConfig); 0 = the last three
  max_route_jump_m: 2.0  # a GRP pose this far (m) beyond the speed model's distance is a wrong match
heuristics:
  enabled: true
  turn_angle_deg: 40.0
  # calibrated to this network (paper: 0.04 / 0.1 on DROID-SLAM's confidence):
  #   .venv/bin/python train/calibrate_heuristics.py  -> confidence_high = p10 of clear pairs, low = 0.4 x high
  confidence_low: 0.015
  confidence_high: 0.038
  threshold_low: 1.8
  threshold_high: 2.4
  max_gap_s: 0.25
