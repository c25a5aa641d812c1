# MDS with classical correspondences: OpenCV SGBM on the stereo edge and DIS flow on the
# temporal edges, consistency-checked, on the same 1/8 grid, through the same windowed BA.
# A CPU method for real data, and the reference the learned network must beat.
# DIS does not flag its wrong matches (a road match can pass the forward-backward check
# 14 px off), so BA reweights by the residual (robust_px), tracking runs 4 rounds of one
# (free) revision each, and the keyframe decision uses the flow the tracked pose induces.
# Everything else is MDS (the code defaults, see mds.yaml).
name: MDS (classical)
source: classical
# at the default 192x640: on KITTI 0.083 m clear / 0.286 m heavy rain, against 0.429 / 0.890 m at 96x320
frontend:
  edge_radius: 1  # DIS matches fail over two keyframes at 10 Hz driving (KITTI: 0.39 m vs 0.47 m)
  track_iters: 1
  track_rounds: 4
  motion_filter: induced
  robust_px: 0.3
grp:
  enabled: false
heuristics:
  enabled: false
