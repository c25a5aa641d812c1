# The synthetic benchmark of synthetic_rain.yaml with the routes a routing service would
# give: each drive's route.geojson is `jaxloc route` on the rendered city's map.osm, from
# the drive's start to its goal (the drive's streets as via points where the shortest
# path turns elsewhere), not the drive's own road centreline. Junction geometry, polyline
# corners and no lane knowledge: what GRP and the route prior meet on real data.
# The images are the same as synthetic_rain.yaml's (same presets and seeds).
#
#   jaxloc eval --suite eval/suites/synthetic_rain_routed.yaml --out runs/synthetic_rain_routed
name: synthetic_rain_routed
description: synthetic_rain.yaml with routes from jaxloc route on the city's map.osm
configs: [configs/mds.yaml, configs/mds_cgrp_h.yaml, configs/mds_rp_h.yaml, configs/mds_hold.yaml]
thresholds: [2.4]
set: []
sequences:
  - {name: clear, preset: clear, frames: 600, seed: 11, height: 96, width: 320, route_source: routed}
  - {name: rain, preset: light_rain, frames: 600, seed: 11, height: 96, width: 320, route_source: routed}
  - {name: rain_alt_route, preset: light_rain, frames: 600, seed: 11, height: 96, width: 320, route_variant: alt, route_source: routed}
  - {name: night_rain, preset: night_rain, frames: 600, seed: 23, height: 96, width: 320, route_source: routed}
  - name: heavy_rain_traffic
    preset: heavy_rain
    frames: 600
    seed: 37
    height: 96
    width: 320
    route_source: routed
    set: [traffic.lead_vehicle_prob=1.0, traffic.oncoming_per_km=30.0]
