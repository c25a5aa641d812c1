"""The synthetic city as an OSM extract: map.osm geo-referenced like the route (checked
with pyproj and ElementTree, not jaxloc's readers), and the route `jaxloc route` makes on
it from start to goal follows the drive within the lane offset (plus what the car's
corner fillet cuts off), without a lane offset of its own."""

from __future__ import annotations

import json
import pathlib
import xml.etree.ElementTree as ET

import numpy as np
import pytest

pytest.importorskip("osmnx", reason="routing needs jaxloc[osm] (osmnx, networkx)")

from jaxloc import synth  # noqa: E402
from jaxloc.cli.main import main  # noqa: E402
from jaxloc.config import load_config  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def small():
    return load_config(synth.SynthConfig, ROOT / "configs" / "synth_small.yaml")


def _project(lonlat: np.ndarray, proj: str) -> np.ndarray:
    from pyproj import CRS, Transformer

    tf = Transformer.from_crs(CRS.from_epsg(4326), CRS.from_proj4(proj), always_xy=True)
    x, y = tf.transform(lonlat[:, 0], lonlat[:, 1])
    return np.stack([x, y], 1)


def test_map_osm_is_the_city(small, tmp_path):
    sd = synth.prepare_drive(small, 20, seed=3)
    path = tmp_path / "map.osm"
    synth.write_city_osm(path, sd.city, small.geo)
    root = ET.parse(path).getroot()
    nodes = {n.get("id"): (float(n.get("lon")), float(n.get("lat"))) for n in root.iter("node")}
    ways = list(root.iter("way"))
    assert len(ways) == len(sd.city.edges)
    proj = synth.map_projection(small.geo)
    for e, w in enumerate(ways):
        tags = {t.get("k"): t.get("v") for t in w.iter("tag")}
        assert tags["highway"] == "residential" and tags["oneway"] == "no"
        pts = _project(np.array([nodes[nd.get("ref")] for nd in w.iter("nd")]), proj)
        np.testing.assert_allclose(pts, sd.city.edge_points[e], atol=2e-4)  # 1e-9 deg in the file


@pytest.mark.parametrize("seed", [1, 2])  # default city: seed 1 and 2 need via points (measured)
def test_routed_route_follows_the_drive(tmp_path, seed):
    cfg = synth.SynthConfig()
    sd = synth.prepare_drive(cfg, 200, seed=seed)
    osm = tmp_path / "map.osm"
    synth.write_city_osm(osm, sd.city, cfg.geo)
    bound = synth.follow_distance_m(cfg)
    lonlat, n_via = synth.routed_route(osm, sd.drive, cfg.geo, bound)
    xy = _project(lonlat, synth.map_projection(cfg.geo))
    ct = synth.cross_track_m(sd.drive.xy, xy)
    lane = 0.5 * cfg.city.lane_width_m
    print(f"seed {seed}: via {n_via}, cross-track median {np.median(ct):.3f} m, max {ct.max():.3f} m (bound {bound:.3f})")
    assert ct.max() <= bound
    assert abs(np.median(ct) - lane) <= cfg.drive.lane_wander_m + 0.1  # the lane offset, not more
    # the route starts on the road centreline beside the car and ends at the goal
    assert np.linalg.norm(xy[0] - sd.drive.xy[0]) == pytest.approx(lane, abs=cfg.drive.lane_wander_m + 0.05)
    goal = synth.route_centreline(sd.drive)[-1]
    assert np.linalg.norm(xy[-1] - goal) < 0.01
    # vertices lie on the roads of map.osm (junction geometry, no lane offset)
    segs = sd.city.segments()
    dists = []
    for p in xy:
        a, b = segs["a"].astype(float), segs["b"].astype(float)
        t = np.clip(((p - a) * (b - a)).sum(1) / ((b - a) ** 2).sum(1), 0, 1)
        dists.append(np.linalg.norm(p - (a + t[:, None] * (b - a)), axis=1).min())
    assert max(dists) < 0.01
    assert n_via > 0  # the shortest start -> goal path takes other streets here


def test_synth_writes_map_and_routed_route(tmp_path):
    args = ["--frames", "2", "--seed", "2", "--height", "48", "--width", "160", "--config", str(ROOT / "configs/synth_small.yaml"), "--no-progress"]
    out = tmp_path / "s"
    assert main(["synth", str(out), "--route-source", "routed", *args]) == 0
    assert (out / "map.osm").is_file()
    route = json.loads((out / "route.geojson").read_text())["features"][0]
    assert route["properties"]["kind"].startswith("shortest drivable route on map.osm")
    meta = json.loads((out / "meta.json").read_text())
    assert meta["route"]["source"] == "routed"
    from jaxloc.grp import GrpConfig, load_route

    loaded = load_route(out / "route.geojson", GrpConfig(), start_latlon=tuple(meta["start_latlon"]))
    assert float(loaded.route.length) > 100.0  # runs on past the 2 frames
    # `jaxloc route` on map.osm from the start to the goal reproduces the shipped route
    assert route["properties"]["via_points"] == 0
    coords = np.array(route["geometry"]["coordinates"])
    lat, lon = meta["start_latlon"]
    argv = ["route", str(out / "map.osm"), "--from", f"{lat},{lon}", "--to", f"{coords[-1, 1]},{coords[-1, 0]}", "--out", str(tmp_path / "r.gpx")]
    assert main(argv) == 0
    from jaxloc.grp import read_route_latlon

    np.testing.assert_allclose(read_route_latlon(tmp_path / "r.gpx")[:, ::-1], coords, atol=1e-7)  # GeoJSON keeps 8 decimals


def test_a_suite_sequence_can_take_the_routed_route(tmp_path):
    """`route_source: routed` in a suite renders the drive with the routed route; a
    sequence without it keeps the folder name it had before the field existed (the
    sha1 of its other fields), so cached renders stay valid."""
    import hashlib

    from jaxloc.config import config_to_dict
    from jaxloc.evaluate import SuiteSequence, ensure_sequence

    kw = dict(name="s", preset="clear", frames=2, seed=2, height=48, width=160)
    plain, routed = SuiteSequence(**kw), SuiteSequence(**kw, route_source="routed")
    old = {k: v for k, v in config_to_dict(plain).items() if k not in ("name", "path", "route_source")}
    name = f"s-{hashlib.sha1(json.dumps(old, sort_keys=True).encode()).hexdigest()[:10]}"
    a = ensure_sequence(plain, ROOT, tmp_path)
    b = ensure_sequence(routed, ROOT, tmp_path)
    assert a.name == name and b.name != name
    kinds = [json.loads((d / "route.geojson").read_text())["features"][0]["properties"]["kind"] for d in (a, b)]
    assert kinds[0] == "road centreline" and kinds[1].startswith("shortest drivable route on map.osm")
    assert (a / "image_0" / "000001.png").read_bytes() == (b / "image_0" / "000001.png").read_bytes()
