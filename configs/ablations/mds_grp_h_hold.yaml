# MDS+GRP+H with the rest hold (heuristic (f), docs/design.md): the paper's method plus
# the hold, the ablation that shows where its failure on the rendered rain drive came
# from (docs/results.md, "The rest hold").
name: MDS+GRP+H+hold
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
  use_rest_hold: true
