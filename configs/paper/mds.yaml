# The paper's setup of configs/mds.yaml: a new keyframe starts where DROID-SLAM starts it
# (the previous keyframe's pose and mean inverse depth), and with the GRP on, every
# keyframe starts from the anticipated pose (the route at turns, constant velocity
# elsewhere), which is what the paper's GRP replaced DROID's initialisation with.
# MDS: bounded-memory DROID-style stereo VO (the paper's "Modified DROID-SLAM" baseline).
# Fixed keyframe threshold (heuristics.fixed_threshold, DROID's 2.4), no route.
name: MDS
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
  enabled: false
heuristics:
  enabled: false
  fixed_threshold: 2.4
