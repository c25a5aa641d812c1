"""`jaxloc route` on a hand-written OSM extract: shortest drivable path by length, one-way
streets, footways and private roads left out, waypoints snapped onto their road, via
points, GeoJSON/GPX that the route loader reads; one-line errors.

The extract is placed with pyproj's geodesic (not jaxloc's projection); the expected
routes are worked out by hand on the grid below (metres east, north of the origin):

    4 (0,100) ---- 5 (100,100) ---- 6 (180,100)        8 (500,500) ---- 9 (600,500)
    |               ^ one-way        |   \\ footway 2-6       (island, reached only by
    |               | north          |     \\                   the private road 6-8)
    1 (0,0) ------ 2 (100,0) ------- 3 (180,0)
"""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

pytest.importorskip("osmnx", reason="routing needs jaxloc[osm] (osmnx, networkx)")

from jaxloc.cli.main import main  # noqa: E402
from jaxloc.grp import read_route_latlon  # noqa: E402

ORIGIN = (49.0, 8.4)
NODES = {1: (0, 0), 2: (100, 0), 3: (180, 0), 4: (0, 100), 5: (100, 100), 6: (180, 100), 8: (500, 500), 9: (600, 500)}
WAYS = [
    ([1, 2, 3], {"highway": "residential"}),
    ([4, 5, 6], {"highway": "residential"}),
    ([1, 4], {"highway": "residential"}),
    ([3, 6], {"highway": "residential"}),
    ([2, 5], {"highway": "tertiary", "oneway": "yes"}),
    ([2, 6], {"highway": "footway"}),
    ([6, 8], {"highway": "residential", "access": "private"}),
    ([8, 9], {"highway": "residential"}),
]


def _geod():
    from pyproj import Geod

    return Geod(ellps="WGS84")


def to_latlon(en) -> tuple[float, float]:
    """(east, north) m from ORIGIN -> (lat, lon) along geodesics (east first, then north)."""
    g = _geod()
    e, n = float(en[0]), float(en[1])
    lon, lat, _ = g.fwd(ORIGIN[1], ORIGIN[0], 90.0, e) if e else (ORIGIN[1], ORIGIN[0], 0)
    lon, lat, _ = g.fwd(lon, lat, 0.0, n) if n else (lon, lat, 0)
    return lat, lon


def to_en(latlon: np.ndarray) -> np.ndarray:
    """Inverse of to_latlon for checking: (east, north) via geodesic distances."""
    g = _geod()
    out = []
    for la, lo in latlon:
        _, _, e = g.inv(ORIGIN[1], la, lo, la)  # along the parallel at la
        _, _, n = g.inv(lo, ORIGIN[0], lo, la)
        out.append((np.sign(lo - ORIGIN[1]) * e, np.sign(la - ORIGIN[0]) * n))
    return np.array(out)


@pytest.fixture(scope="module")
def extract(tmp_path_factory) -> pathlib.Path:
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', '<osm version="0.6" generator="test">']
    for i, en in NODES.items():
        la, lo = to_latlon(en)
        lines.append(f'  <node id="{i}" lat="{la:.10f}" lon="{lo:.10f}"/>')
    for j, (nds, tags) in enumerate(WAYS, 100):
        lines.append(f'  <way id="{j}">')
        lines += [f'    <nd ref="{n}"/>' for n in nds]
        lines += [f'    <tag k="{k}" v="{v}"/>' for k, v in tags.items()]
        lines.append("  </way>")
    lines.append("</osm>")
    p = tmp_path_factory.mktemp("osm") / "grid.osm"
    p.write_text("\n".join(lines))
    return p


def _ll(en) -> str:
    la, lo = to_latlon(en)
    return f"{la:.10f},{lo:.10f}"


def _route(extract, tmp_path, start, goal, via=(), suffix=".geojson", capsys=None):
    out = tmp_path / f"r{suffix}"
    args = ["route", str(extract), "--from", _ll(start), "--to", _ll(goal), "--out", str(out)]
    for v in via:
        args += ["--via", _ll(v)]
    assert main(args) == 0
    summary = json.loads(capsys.readouterr().out) if capsys else None
    return to_en(read_route_latlon(out)), summary, out


@pytest.mark.parametrize(
    "start,goal,via,expected",
    [
        # north over the one-way 2->5: 50 + 100 + 50 = 200 m
        ((50, -5), (150, 105), (), [(50, 0), (100, 0), (100, 100), (150, 100)]),
        # back south: not against the one-way, not along the footway 6-2 (208 m);
        # east round 6-3 (30 + 100 + 80 + 50 = 260 m) beats west round 4-1 (300 m)
        ((150, 105), (50, -5), (), [(150, 100), (180, 100), (180, 0), (100, 0), (50, 0)]),
        # via the west street: 50 + 50 + 50 + 100 + 50 = 300 m
        ((50, -5), (150, 105), ((-3, 50),), [(50, 0), (0, 0), (0, 50), (0, 100), (100, 100), (150, 100)]),
    ],
)
def test_shortest_drivable_route(extract, tmp_path, capsys, start, goal, via, expected):
    got, summary, _ = _route(extract, tmp_path, start, goal, via, capsys=capsys)
    expected = np.array(expected, float)
    print(np.round(got, 3))
    assert got.shape == expected.shape
    np.testing.assert_allclose(got, expected, atol=0.05)  # 5 cm: the 1e-10 deg file precision is far below
    length = np.linalg.norm(np.diff(expected, axis=0), axis=1).sum()
    assert summary["length_m"] == pytest.approx(length, abs=0.05)
    assert summary["snap_m"] == pytest.approx([5.0] * len(summary["snap_m"]) if not via else [5.0, 3.0, 5.0], abs=0.05)


def test_gpx_equals_geojson_and_loads_as_a_route(extract, tmp_path, capsys):
    from jaxloc.grp import GrpConfig, load_route

    a, _, ga = _route(extract, tmp_path, (50, -5), (150, 105), capsys=capsys)
    b, _, gb = _route(extract, tmp_path, (50, -5), (150, 105), suffix=".gpx", capsys=capsys)
    np.testing.assert_allclose(a, b, atol=1e-3)
    loaded = load_route(ga, GrpConfig(), start_latlon=to_latlon((50, -5)))
    # smoothing rounds the two corners, so the loaded route is a little shorter than 200 m
    assert 190.0 < float(loaded.route.length) <= 200.5
    assert loaded.geo.source == str(ga)


def test_route_errors(extract, tmp_path, capsys):
    empty = tmp_path / "empty.osm"
    empty.write_text('<?xml version="1.0"?><osm version="0.6"></osm>')
    broken = tmp_path / "broken.osm"
    broken.write_text('<?xml version="1.0"?><osm version="0.6"><node id="1" lat="49"')
    paths = tmp_path / "paths.osm"
    paths.write_text(extract.read_text().replace('v="residential"', 'v="footway"').replace('v="tertiary"', 'v="footway"'))
    cases = [
        (extract, (300, 300), (150, 105), "--from", "is 233 m from the nearest drivable road (at most 50 m)"),
        (extract, (50, -5), (550, 505), "--to", "no drivable path from --from to --to"),
        (empty, (0, 0), (1, 1), "", "empty extract: no ways"),
        (broken, (0, 0), (1, 1), "", "not valid OSM XML"),
        (paths, (0, 0), (1, 1), "", "no drivable road in the extract"),
        (tmp_path / "none.osm", (0, 0), (1, 1), "", "no such OSM file"),
    ]
    for osm, a, b, _, msg in cases:
        code = main(["route", str(osm), "--from", _ll(a), "--to", _ll(b), "--out", str(tmp_path / "x.geojson")])
        err = capsys.readouterr().err.strip().splitlines()
        assert code == 2 and len(err) == 1 and err[0].startswith(f"jaxloc: error: {osm}: ") and msg in err[0], err
    assert not (tmp_path / "x.geojson").exists()
    assert main(["route", str(extract), "--from", "49.0", "--to", _ll((0, 0)), "--out", str(tmp_path / "y.geojson")]) == 2
    assert "jaxloc: error: --from: expected LAT,LON" in capsys.readouterr().err
