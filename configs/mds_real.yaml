# MDS for real cameras: the learned VO at 192x640 (the real bank's size; the benchmark's
# rendered drives are 96x320) with BA reweighting each target by its residual (Cauchy IRLS,
# 0.1 cells at 1/8, in tracking from the second round and at every window iteration).
# On kitti_clip and its jaxloc-weather versions, medians of 5: 0.086 m clear, 0.221 m heavy
# rain, 0.264 m night rain; ORB-VO 0.090 / 0.337 / 0.348 m (docs/results.md, "The
# learned VO at 192x640 with residual reweighting"). robust_px was chosen on
# kitti_raw_0926_0001 against ORB-VO's trajectory (3 runs each: 0 -> 0.283 m, 0.1 -> 0.201 m),
# never on kitti_clip; on kitti_raw_0926_extract against ORB-VO (no ground truth) it is not
# better (3-D +15 %, ground plane -8 %). About 4x the time per frame of mds.yaml.
name: MDS (192x640)
height: 192
width: 640
frontend:
  robust_px: 0.1
