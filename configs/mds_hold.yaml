# MDS+hold: MDS with one heuristic, the rest hold (jaxloc.heuristics.HeuristicsConfig,
# (f)): where the images say the car stands still the pose is held and no keyframe is
# added. The ablation that separates the hold's gain from the route prior's in MDS+RP+H.
name: MDS+hold
grp:
  enabled: false
heuristics:
  enabled: true
  use_confidence_threshold: false
  use_low_confidence_mode: false
  use_rest: false
  use_max_gap: false
  use_turn_check: false
  use_rest_hold: true
  fixed_threshold: 2.4
