# The paper's setup of configs/mds.yaml: a new keyframe starts where DROID-SLAM starts it
# (the previous keyframe's pose and mean inverse depth), and with the GRP on, every
# keyframe starts from the anticipated pose (the route at turns, constant velocity
# elsewhere), which is what the paper's GRP replaced DROID's initialisation with.
# MDS: bounded-memory DROID-style stereo VO (the paper's "Modified DROID-SLAM" baseline).
# Fixed keyframe threshold (heuristics.fixed_threshold, DROID's 2.4), no route.
# The code defaults are this method (jaxloc.slam.MethodConfig): learned source, 96x320,
# chunk 32, an 8-keyframe window with edges to 2 neighbours, 2 tracking rounds,
# thresholds in 1/8 px of a 640-wide image; the other methods set what differs.
name: MDS
frontend:
  prediction_init: always
  keyframe_init: previous_keyframe
  active_keyframes: 0  # DROID-SLAM's frontend revises every edge of the window at every keyframe
grp:
  enabled: false
heuristics:
  enabled: false
