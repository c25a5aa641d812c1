# The paper's setup of configs/mds_grp_h.yaml: a new keyframe starts where DROID-SLAM starts it
# (the previous keyframe's pose and mean inverse depth), and with the GRP on, every
# keyframe starts from the anticipated pose (the route at turns, constant velocity
# elsewhere), which is what the paper's GRP replaced DROID's initialisation with.
# MDS+GRP+H: GRP anticipation plus the keyframe heuristics (confidence-scaled threshold,
# low-confidence mode, rest, 0.25 s max gap, infeasible-turn replacement).
# Everything else is MDS (the code defaults, see mds.yaml).
name: MDS+GRP+H
frontend:
  prediction_init: always
  keyframe_init: previous_keyframe
  active_keyframes: 0  # DROID-SLAM's frontend revises every edge of the window at every keyframe
grp:
  enabled: true
  curvature_baseline_m: 8.0  # curvature over >= 8 m of keyframes (see GrpConfig); 0 = the last three
  max_route_jump_m: 2.0  # a GRP pose this far (m) beyond the speed model's distance is a wrong match
heuristics:
  enabled: true
  # calibrated to this network (paper: 0.04 / 0.1 on DROID-SLAM's confidence):
  #   .venv/bin/python train/calibrate_heuristics.py  -> confidence_high = p10 of clear pairs, low = 0.4 x high
  confidence_low: 0.021
  confidence_high: 0.053
