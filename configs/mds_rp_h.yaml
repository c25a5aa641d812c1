# MDS+RP+H: the route prior (mds_rp.yaml) plus the keyframe heuristics
# (confidence-scaled threshold, low-confidence mode, rest, 0.25 s max gap,
# infeasible-turn replacement by the constant-velocity prediction) and the rest hold
# (where the images say the car stands still, the pose is held: no creep at stops).
name: MDS+RP+H
frontend:
  # No residual reweighting (the default's 0.1): it lets the prior outvote the images
  # after a bend. On the routed suite MDS+RP+H with it: night rain 7.40 m against 1.53,
  # one heavy-rain run 21.4 m (docs/results.md, "The default: 192x640 with residual
  # reweighting").
  robust_px: 0.0
route_prior:
  enabled: true
heuristics:
  enabled: true
  # calibrated to this network (paper: 0.04 / 0.1 on DROID-SLAM's confidence):
  #   .venv/bin/python train/calibrate_heuristics.py  -> confidence_high = p10 of clear pairs, low = 0.4 x high
  confidence_low: 0.021
  confidence_high: 0.053
  use_rest_hold: true
