# MDS+RP: MDS with the route as a soft prior in BA (cross-track and heading residuals of
# every free keyframe, and of every tracked frame, against the route re-aligned online;
# along-track free; Cauchy loss; off where the car has left the route). No anticipation:
# keyframes start from the tracked pose as in MDS. See jaxloc.grp.RoutePriorConfig.
name: MDS+RP
frontend:
  # No residual reweighting (the default's 0.1): it lets the prior outvote the images
  # after a bend. On the routed suite MDS+RP+H with it: night rain 7.40 m against 1.53,
  # one heavy-rain run 21.4 m (docs/results.md, "The default: 192x640 with residual
  # reweighting").
  robust_px: 0.0
route_prior:
  enabled: true
heuristics:
  # not enabled; the route prior reads its confidence bounds (calibrated to this
  # network, see mds_cgrp_h.yaml) to weigh the route more where the images say less
  confidence_low: 0.021
  confidence_high: 0.053
