# MDS: bounded-memory DROID-style stereo VO (the paper's "Modified DROID-SLAM" baseline).
# Fixed keyframe threshold (heuristics.fixed_threshold, DROID's 2.4), no route.
# The code defaults are this method (jaxloc.slam.MethodConfig): learned source, 96x320,
# chunk 32, an 8-keyframe window with edges to 2 neighbours (a new keyframe updates the
# 7 edges of the newest one, the others keep their last revision), 2 tracking rounds,
# thresholds in 1/8 px of a 640-wide image; the other methods set what differs.
name: MDS
grp:
  enabled: false
heuristics:
  enabled: false
