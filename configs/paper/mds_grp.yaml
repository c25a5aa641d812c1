# The paper's setup of configs/mds_grp.yaml: a new keyframe starts where DROID-SLAM starts it
# (the previous keyframe's pose and mean inverse depth), and with the GRP on, every
# keyframe starts from the anticipated pose (the route at turns, constant velocity
# elsewhere), which is what the paper's GRP replaced DROID's initialisation with.
# MDS+GRP: the next keyframe's BA initialisation is anticipated along the global
# reference path at turns (Menger curvature > 0.05), constant velocity otherwise.
# Everything else is MDS (the code defaults, see mds.yaml).
name: MDS+GRP
frontend:
  prediction_init: always
  keyframe_init: previous_keyframe
  active_keyframes: 0  # DROID-SLAM's frontend revises every edge of the window at every keyframe
grp:
  enabled: true
  curvature_baseline_m: 8.0  # curvature over >= 8 m of keyframes (see GrpConfig); 0 = the last three
  max_route_jump_m: 2.0  # a GRP pose this far (m) beyond the speed model's distance is a wrong match
heuristics:
  enabled: false
