# MDS+GRP+H: GRP anticipation plus the keyframe heuristics (confidence-scaled threshold,
# low-confidence mode, rest, 0.25 s max gap, infeasible-turn replacement).
# Everything else is MDS (the code defaults, see mds.yaml).
name: MDS+GRP+H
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
