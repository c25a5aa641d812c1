# Synthetic benchmark in the spirit of the paper's Oxford RobotCar selection: a clear
# reference, rain, rain on an alternate route through the same city, rain at night,
# and heavy rain with large moving objects (a bus/van ahead in most of the drive, dense
# oncoming traffic). Fixed seeds; rendered on first use into the cache
# ($JAXLOC_CACHE, default ~/.cache/jaxloc/sequences) and reused afterwards.
#
#   jaxloc eval --suite eval/suites/synthetic_rain.yaml --out runs/synthetic_rain
name: synthetic_rain
description: clear / rain / rain alt route / night rain / heavy rain + large moving objects, 96x320 (the methods run them at that size, never enlarging frames)
configs: [configs/mds.yaml, configs/mds_grp.yaml, configs/mds_grp_h.yaml, configs/mds_cgrp_h.yaml, orb-vo]
thresholds: [1.2, 1.8, 2.4, 3.0]
set: []
sequences:
  - {name: clear, preset: clear, frames: 600, seed: 11, height: 96, width: 320}
  - {name: rain, preset: light_rain, frames: 600, seed: 11, height: 96, width: 320}
  - {name: rain_alt_route, preset: light_rain, frames: 600, seed: 11, height: 96, width: 320, route_variant: alt}
  - {name: night_rain, preset: night_rain, frames: 600, seed: 23, height: 96, width: 320}
  - name: heavy_rain_traffic
    preset: heavy_rain
    frames: 600
    seed: 37
    height: 96
    width: 320
    set: [traffic.lead_vehicle_prob=1.0, traffic.oncoming_per_km=30.0]
