# jaxloc synth: the benchmark city (6x6 blocks around Oxford), 16 Hz, 192x640 RobotCar-like rig.
# Keys mirror jaxloc.synth.SynthConfig; unknown keys are an error.
city:
  blocks_x: 6
  blocks_y: 6
  block_min_m: 45.0
  block_max_m: 115.0
  node_jitter_m: 9.0
  curved_fraction: 0.2
drive:
  fps: 16.0
  cruise_min_mps: 8.0
  cruise_max_mps: 14.0
  stops: 2
  drive_side: left
camera:
  height: 192
  width: 640
  fx_per_width: 0.75
  baseline_m: 0.24
  mount_height_m: 1.5
traffic:
  moving_objects: true
  lead_vehicle_prob: 0.6
  oncoming_per_km: 10.0
geo:
  origin_lat: 51.7520
  origin_lon: -1.2577
