"""OpenStreetMap extracts: drivable road graphs, shortest routes, writing ``.osm`` XML.

Host side only (osmnx, networkx, pyproj; the ``jaxloc[osm]`` extra)::

    graph = load_drive_graph("city.osm")                      # drivable ways, one-way kept
    r = route_on_graph(graph, [(lat0, lon0), (lat1, lon1)])   # start, via..., goal
    r.latlon, r.length_m                                      # (M, 2) deg, m
    write_route("route.geojson", r)                           # or .gpx; jaxloc run --route reads it
"""

from jaxloc.osm._graph import DRIVABLE_HIGHWAYS as DRIVABLE_HIGHWAYS, DriveGraph as DriveGraph, load_drive_graph as load_drive_graph
from jaxloc.osm._route import OsmRoute as OsmRoute, route_on_graph as route_on_graph, write_route as write_route
from jaxloc.osm._write import OsmWay as OsmWay, write_osm_xml as write_osm_xml
