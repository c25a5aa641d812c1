# MDS+GRP: the next keyframe's BA initialisation is anticipated along the global
# reference path at turns (Menger curvature > 0.05), constant velocity otherwise.
# Everything else is MDS (the code defaults, see mds.yaml).
name: MDS+GRP
grp:
  enabled: true
  curvature_baseline_m: 8.0  # curvature over >= 8 m of keyframes (see GrpConfig); 0 = the last three
  max_route_jump_m: 2.0  # a GRP pose this far (m) beyond the speed model's distance is a wrong match
heuristics:
  enabled: false
