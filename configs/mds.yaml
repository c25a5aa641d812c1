# MDS: bounded-memory DROID-style stereo VO (the paper's "Modified DROID-SLAM" baseline).
# Fixed keyframe threshold (heuristics.fixed_threshold, DROID's 2.4), no route.
# The code defaults are this method (jaxloc.slam.MethodConfig): learned source at 192x640
# (frames smaller than that run at their own size, never enlarged: the benchmark's
# rendered 96x320 drives at 96x320), BA reweighting each target by its residual
# (frontend.robust_px 0.1, chosen on the training video), chunk 32, an 8-keyframe window
# with edges to 2 neighbours (a new keyframe updates the 7 edges of the newest one, the
# others keep their last revision), 2 tracking rounds, thresholds in 1/8 px of a
# 640-wide image; the other methods set what differs. For ~4x the speed on real images
# at ~4x the error: --set height=96 --set width=320 (docs/results.md, "The working size
# on real images").
name: MDS
grp:
  enabled: false
heuristics:
  enabled: false
