# The paper's setup of configs/mds.yaml: a new keyframe starts where DROID-SLAM starts it
# (the previous keyframe's pose and mean inverse depth), and with the GRP on, every
# keyframe starts from the anticipated pose (the route at turns, constant velocity
# elsewhere), which is what the paper's GRP replaced DROID's initialisation with.
# MDS: bounded-memory DROID-style stereo VO (the paper's "Modified DROID-SLAM" baseline).
# Fixed keyframe threshold (heuristics.fixed_threshold, DROID's 2.4), no route.
# Everything else is configs/mds.yaml (the code defaults: learned source at 192x640 with
# residual reweighting, frames never enlarged, chunk 32, an 8-keyframe window with edges
# to 2 neighbours, 2 tracking rounds, thresholds in 1/8 px of a 640-wide image). The
# paper-setup tables in docs/results.md were measured at 96x320 without reweighting:
# --set height=96 --set width=320 --set frontend.robust_px=0.
name: MDS
frontend:
  prediction_init: always
  keyframe_init: previous_keyframe
  active_keyframes: 0  # DROID-SLAM's frontend revises every edge of the window at every keyframe
grp:
  enabled: false
heuristics:
  enabled: false
