"""Route input, projection, densify/smooth/heading, alignment, bad-route errors."""

from __future__ import annotations

import json
import math

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np
import polyline
import pytest
from pyproj import Geod

from jaxloc import grp
from jaxloc.errors import JaxlocError

# Google's documented example of the encoded polyline algorithm (precision 5).
GOOGLE_ENCODED = "_p~iF~ps|U_ulLnnqC_mqNvxq`@"
GOOGLE_DECODED = [(38.5, -120.2), (40.7, -120.95), (43.252, -126.453)]

KARLSRUHE = (49.00691204954548, 8.403686357457715)  # start of the KITTI clip's route


def _write(tmp_path, name, text):
    p = tmp_path / name
    p.write_text(text, encoding="utf-8")
    return p


def _straight_latlon(n=5, step_m=20.0, bearing_deg=30.0, start=KARLSRUHE):
    """Points `step_m` apart along a geodesic from `start` (WGS84, pyproj Geod)."""
    g = Geod(ellps="WGS84")
    lon, lat, _ = g.fwd([start[1]] * n, [start[0]] * n, [bearing_deg] * n, [i * step_m for i in range(n)])
    return np.stack([lat, lon], axis=1)


# --- readers -------------------------------------------------------------------------


def test_osrm_polyline5_matches_google_reference_and_package(tmp_path):
    ref = np.array(GOOGLE_DECODED)
    np.testing.assert_allclose(grp.decode_polyline("x", GOOGLE_ENCODED, 5), ref, atol=1e-12)
    np.testing.assert_allclose(np.array(polyline.decode(GOOGLE_ENCODED, 5)), ref, atol=1e-12)
    p = _write(tmp_path, "route.json", json.dumps({"code": "Ok", "routes": [{"geometry": GOOGLE_ENCODED}]}))
    np.testing.assert_allclose(grp.read_route_latlon(p), ref, atol=1e-12)


def test_osrm_polyline6_detected(tmp_path):
    ll = _straight_latlon()
    enc6 = polyline.encode([tuple(x) for x in ll], 6)
    p = _write(tmp_path, "route.json", json.dumps({"code": "Ok", "routes": [{"geometry": enc6, "distance": 80.0}]}))
    # 49° decoded at precision 5 would be 490°: only precision 6 is in range
    np.testing.assert_allclose(grp.read_route_latlon(p), ll, atol=1e-6)
    # near the equator both precisions are in range: the start position decides
    small = np.array([[1.234567, 2.345678], [1.234667, 2.345778], [1.234767, 2.345878]])
    enc = polyline.encode([tuple(x) for x in small], 6)
    p2 = _write(tmp_path, "eq.json", json.dumps({"routes": [{"geometry": enc}]}))
    np.testing.assert_allclose(grp.read_route_latlon(p2, near_latlon=(1.2346, 2.3457)), small, atol=1e-6)
    np.testing.assert_allclose(grp.read_route_latlon(p2, near_latlon=(12.346, 23.457)), small * 10, atol=1e-5)
    np.testing.assert_allclose(grp.read_route_latlon(p2, polyline_precision=6), small, atol=1e-6)


def test_osrm_geojson_geometry_and_error_code(tmp_path):
    ll = _straight_latlon()
    geom = {"type": "LineString", "coordinates": [[lon, lat] for lat, lon in ll]}
    p = _write(tmp_path, "route.json", json.dumps({"code": "Ok", "routes": [{"geometry": geom}], "waypoints": []}))
    np.testing.assert_allclose(grp.read_route_latlon(p), ll, atol=1e-12)
    bad = _write(tmp_path, "bad.json", json.dumps({"code": "NoRoute", "message": "Impossible route"}))
    with pytest.raises(JaxlocError, match="NoRoute"):
        grp.read_route_latlon(bad)


def test_geojson_variants(tmp_path):
    ll = _straight_latlon()
    coords = [[lon, lat, 110.0] for lat, lon in ll]  # with altitude
    line = {"type": "LineString", "coordinates": coords}
    variants = {
        "line.geojson": line,
        "feature.geojson": {"type": "Feature", "properties": {}, "geometry": line},
        "fc.geojson": {
            "type": "FeatureCollection",
            "features": [{"type": "Feature", "geometry": {"type": "Point", "coordinates": coords[0]}},
                         {"type": "Feature", "properties": {}, "geometry": line}],
        },
        "multi.geojson": {"type": "MultiLineString", "coordinates": [coords[:3], coords[3:]]},
    }
    for name, obj in variants.items():
        got = grp.read_route_latlon(_write(tmp_path, name, json.dumps(obj)))
        np.testing.assert_allclose(got, ll, atol=1e-12, err_msg=name)


def test_kitti_route_geojson(shared_data):
    ll = grp.read_route_latlon(shared_data / "kitti_clip" / "route.geojson")
    assert ll.shape == (10, 2)
    np.testing.assert_allclose(ll[0], KARLSRUHE, atol=1e-12)


def test_gpx_track_and_route(tmp_path):
    ll = _straight_latlon()
    trkpts = "".join(f'<trkpt lat="{a:.9f}" lon="{b:.9f}"><ele>110</ele></trkpt>' for a, b in ll)
    gpx = f'<?xml version="1.0"?><gpx version="1.1" creator="t" xmlns="http://www.topografix.com/GPX/1/1"><trk><trkseg>{trkpts}</trkseg></trk></gpx>'
    np.testing.assert_allclose(grp.read_route_latlon(_write(tmp_path, "a.gpx", gpx)), ll, atol=1e-9)
    rtepts = "".join(f'<rtept lat="{a:.9f}" lon="{b:.9f}"/>' for a, b in ll)
    gpx2 = f'<?xml version="1.0"?><gpx version="1.1" creator="t" xmlns="http://www.topografix.com/GPX/1/1"><rte>{rtepts}</rte></gpx>'
    np.testing.assert_allclose(grp.read_route_latlon(_write(tmp_path, "b.gpx", gpx2)), ll, atol=1e-9)
    empty = '<?xml version="1.0"?><gpx version="1.1" creator="t" xmlns="http://www.topografix.com/GPX/1/1"></gpx>'
    with pytest.raises(JaxlocError, match="no track points"):
        grp.read_route_latlon(_write(tmp_path, "c.gpx", empty))
    with pytest.raises(JaxlocError, match="invalid GPX"):
        grp.read_route_latlon(_write(tmp_path, "d.gpx", "<gpx><trk>"))


def test_csv(tmp_path):
    ll = _straight_latlon()
    text = "name,Lat,Lon\n" + "".join(f"p{i},{a:.10f},{b:.10f}\n" for i, (a, b) in enumerate(ll))
    np.testing.assert_allclose(grp.read_route_latlon(_write(tmp_path, "r.csv", text)), ll, atol=1e-9)
    with pytest.raises(JaxlocError, match="lat,lon"):
        grp.read_route_latlon(_write(tmp_path, "s.csv", "x,y\n1,2\n3,4\n"))
    with pytest.raises(JaxlocError, match="line 3"):
        grp.read_route_latlon(_write(tmp_path, "t.csv", "lat,lon\n1,2\nfoo,4\n"))


@pytest.mark.parametrize(
    "name,text,match",
    [
        ("one.geojson", json.dumps({"type": "LineString", "coordinates": [[8.4, 49.0]]}), "at least 2 points"),
        ("bad.geojson", "{not json", "invalid JSON"),
        ("nolines.geojson", json.dumps({"type": "Point", "coordinates": [8.4, 49.0]}), "no LineString"),
        ("swap.geojson", json.dumps({"type": "LineString", "coordinates": [[35.68, 139.76], [35.69, 139.76]]}), "swapped"),  # Tokyo, [lat, lon]
        ("str.geojson", json.dumps({"type": "LineString", "coordinates": [["a", "b"], [1, 2]]}), "number pairs"),
        ("nan.csv", "lat,lon\nnan,1\n2,3\n", "NaN"),
    ],
)
def test_bad_route_files_raise_one_line_errors(tmp_path, name, text, match):
    p = _write(tmp_path, name, text)
    with pytest.raises(JaxlocError, match=match) as e:
        grp.read_route_latlon(p)
    assert e.value.path == str(p) and "\n" not in str(e.value)


def test_missing_and_unreadable_route(tmp_path):
    with pytest.raises(JaxlocError, match="not found"):
        grp.read_route_latlon(tmp_path / "nope.geojson")
    with pytest.raises(JaxlocError, match="directory"):
        grp.read_route_latlon(tmp_path)
    (tmp_path / "bin.gpx").write_bytes(b"\xff\xfe\x00\x81")
    with pytest.raises(JaxlocError, match="UTF-8"):
        grp.read_route_latlon(tmp_path / "bin.gpx")
    # all points coincide: fewer than 2 distinct points
    p = _write(tmp_path, "same.geojson", json.dumps({"type": "LineString", "coordinates": [[8.4, 49.0]] * 3}))
    with pytest.raises(JaxlocError, match="at least 2 distinct"):
        grp.load_route(p, grp.GrpConfig())


# --- projection, densify, smooth -------------------------------------------------------


def test_local_projection_preserves_distances_and_round_trips(rng):
    proj = grp.LocalProjection(*KARLSRUHE)
    ll = np.array(KARLSRUHE) + rng.uniform(-0.01, 0.01, (20, 2))  # ~1 km around the origin
    en = proj.to_local(ll)
    np.testing.assert_allclose(proj.to_latlon(en), ll, atol=1e-10)
    np.testing.assert_allclose(proj.to_local(np.array([KARLSRUHE])), 0.0, atol=1e-6)
    g = Geod(ellps="WGS84")
    for i in range(0, 20, 2):
        az, _, d = g.inv(ll[i, 1], ll[i, 0], ll[i + 1, 1], ll[i + 1, 0])
        d_tm = np.linalg.norm(en[i + 1] - en[i])
        assert abs(d_tm - d) / d < 2e-5  # TM scale error ~ (x/R)^2/2 at 1 km
    # east is +x, north is +z: a point due north of the origin has x ~ 0, z > 0
    lon, lat, _ = g.fwd(KARLSRUHE[1], KARLSRUHE[0], 0.0, 100.0)
    np.testing.assert_allclose(proj.to_local(np.array([[lat, lon]]))[0], [0.0, 100.0], atol=1e-3)


def test_densify_spacing_and_vertices():
    xy = np.array([[0.0, 0.0], [0.0, 10.0], [7.0, 10.0], [7.0, 10.0]])  # with a duplicate vertex
    d = grp.densify(xy, 0.5)
    seg = np.linalg.norm(np.diff(d, axis=0), axis=1)
    assert seg.max() <= 0.5 + 1e-12
    np.testing.assert_allclose(seg, 17.0 / (len(d) - 1), rtol=1e-9)  # uniform in arc length
    np.testing.assert_allclose(d[[0, -1]], [[0, 0], [7, 10]], atol=1e-12)
    # every sample lies on the polyline
    on_first = np.isclose(d[:, 0], 0.0) & (d[:, 1] <= 10 + 1e-9)
    on_second = np.isclose(d[:, 1], 10.0)
    assert np.all(on_first | on_second)


def test_smooth_straight_is_identity_and_circle_shrinks_by_closed_form():
    line = np.stack([np.linspace(0, 3, 40), np.linspace(0, 50, 40)], 1)
    np.testing.assert_allclose(grp.smooth(line, 9), line, atol=1e-12)
    R, delta, w = 20.0, 0.01, 11
    a = np.arange(0, 600) * delta
    circ = R * np.stack([np.sin(a), np.cos(a)], 1)
    sm = grp.smooth(circ, w)
    # mean of w points on a circle: radius R·sin(wδ/2) / (w·sin(δ/2))
    expect = R * math.sin(w * delta / 2) / (w * math.sin(delta / 2))
    np.testing.assert_allclose(np.linalg.norm(sm[w:-w], axis=1), expect, rtol=1e-10)


def test_prepare_route_headings_and_curvature_on_circle():
    R = 15.0
    a = np.linspace(0, 1.5 * np.pi, 400)
    # clockwise seen from above in (x, z) = (east, north): heading grows, a right turn
    circ = R * np.stack([1 - np.cos(a), np.sin(a)], 1)
    route = grp.prepare_route(circ, spacing_m=0.5, smooth_window_m=0.0)
    n = int(route.count)
    assert route.size == 256 * 2 ** math.ceil(math.log2(n / 256))
    s = np.asarray(route.s[:n])
    np.testing.assert_allclose(np.diff(s), s[-1] / (n - 1), rtol=2e-3)
    np.testing.assert_allclose(s[-1], 1.5 * np.pi * R, rtol=1e-3)  # polygon of 400 points
    np.testing.assert_allclose(np.asarray(route.heading[:n]), s / R, atol=3e-3)
    np.testing.assert_allclose(np.asarray(route.curvature[5 : n - 5]), 1.0 / R, rtol=1e-2)
    # padding repeats the end
    np.testing.assert_array_equal(np.asarray(route.points[n:]), np.repeat(np.asarray(route.points[n - 1 : n]), route.size - n, 0))
    with pytest.raises(ValueError, match="max_points"):
        grp.prepare_route(circ, spacing_m=0.5, max_points=64)


def _zigzag(n=10, spacing=8.0, amp=0.3, heading_deg=35.0):
    """A routing service's straight street: vertices `spacing` m apart, alternately
    `amp` m left and right of the road (x, z), the road at `heading_deg`."""
    h = math.radians(heading_deg)
    fwd, right = np.array([math.sin(h), math.cos(h)]), np.array([math.cos(h), -math.sin(h)])
    k = np.arange(n)
    return k[:, None] * spacing * fwd + (amp * np.where(k % 2, 1.0, -1.0))[:, None] * right


def _chord_distance(p, a, b):
    t = np.clip(np.dot(p - a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
    return float(np.linalg.norm(p - (a + t * (b - a))))


def test_zigzags_are_dropped_and_curves_and_corners_kept():
    zz = _zigzag()
    kept, merged = grp.drop_zigzags(zz, 1.0)
    # every interior vertex turns against its neighbours and is within 2 x 0.3 m of their chord
    assert len(kept) == 2 and merged.all()
    np.testing.assert_array_equal(kept[[0, -1]], zz[[0, -1]])
    for p in zz:  # every dropped vertex stays within the tolerance of the line that replaced it
        assert min(_chord_distance(p, a, b) for a, b in zip(kept[:-1], kept[1:])) <= 1.0 + 1e-9
    # the heading of the result is the road's to within atan(2 x 0.3 / 24 m)
    d = np.diff(kept, axis=0)
    np.testing.assert_allclose(np.degrees(np.arctan2(d[:, 0], d[:, 1])), 35.0, atol=math.degrees(math.atan(0.6 / 72.0)))
    # a zig-zag wider than the tolerance is geometry: kept
    assert len(grp.drop_zigzags(_zigzag(amp=0.6), 1.0)[0]) == 10
    # a densely drawn curve turns one way throughout: every vertex kept, at any spacing
    a = np.linspace(0.0, np.pi / 2, 40)
    arc = 12.0 * np.stack([1 - np.cos(a), np.sin(a)], 1)
    np.testing.assert_array_equal(grp.drop_zigzags(arc, 1.0)[0], arc)
    # a corner (an L of two straight legs) and its legs' collinear vertices: nothing turns back
    corner = np.array([[0.0, 0.0], [0.0, 10.0], [0.0, 20.0], [0.2, 30.0], [10.0, 30.0], [20.0, 30.0]])
    np.testing.assert_array_equal(grp.drop_zigzags(corner, 1.0)[0], corner)
    # tolerance 0 drops nothing
    np.testing.assert_array_equal(grp.drop_zigzags(zz, 0.0)[0], zz)


def test_route_heading_sigma_is_the_chords_of_noisy_vertices():
    eps = 0.5
    route = grp.prepare_route(_zigzag(), 0.5, 6.0, zigzag_m=eps)
    kept, merged = grp.drop_zigzags(_zigzag(), 2 * eps)
    n = int(route.count)
    sigma = np.asarray(route.heading_sigma[:n])
    L = np.linalg.norm(np.diff(kept, axis=0), axis=1)
    # closed form on the chords that replaced dropped vertices, atan(sqrt(2) eps / L)
    expect = np.where(merged, np.arctan(math.sqrt(2.0) * eps / L), 0.0)
    assert set(np.round(sigma, 6)) <= set(np.round(expect.astype(np.float32), 6))
    np.testing.assert_allclose(sigma[n // 2], expect[np.searchsorted(np.cumsum(L), np.asarray(route.s[n // 2]) * np.sum(L) / float(route.s[n - 1]))], rtol=1e-6)
    # the smoothed route's heading stays within it of the road's (35 deg)
    psi = np.degrees(np.asarray(route.heading[:n]))
    assert np.abs(psi - 35.0).max() <= math.degrees(math.atan(0.6 / L.min())) + 0.05
    # without de-zig-zagging the chords turn by +-4 deg and the route claims to be exact
    raw = grp.prepare_route(_zigzag(), 0.5, 6.0)
    assert np.abs(np.degrees(np.asarray(raw.heading[: int(raw.count)])) - 35.0).max() > 3.5
    np.testing.assert_array_equal(np.asarray(raw.heading_sigma), 0.0)
    # alignment moves and scales the route: a ratio of lengths stays
    moved = grp.align_route(route, grp.GroundAlignment.from_start(route.points[0], 0.0, jnp.array([3.0, -2.0]), 0.7, 1.3))
    np.testing.assert_array_equal(np.asarray(moved.heading_sigma), np.asarray(route.heading_sigma))


def test_route_fix_heading_sigma_adds_the_routes_in_quadrature():
    params = grp.RoutePriorConfig(enabled=True).to_params()
    route = grp.prepare_route(_zigzag(), 0.5, 6.0, zigzag_m=0.5)
    n = int(route.count)
    i = n // 2
    p, h = route.points[i], route.heading[i]
    fix = grp.route_fix(params, route, p, h)
    rs = float(jnp.interp(fix.s, route.s, route.heading_sigma))
    assert rs > 0
    np.testing.assert_allclose(float(fix.heading_sigma), math.hypot(float(params.sigma_heading_rad), rs), rtol=1e-6)
    # an exact route: the prior's own sigma, to the bit
    exact = grp.prepare_route(np.array([[0.0, 0.0], [0.0, 50.0]]), 0.5, 6.0)
    fix = grp.route_fix(params, exact, jnp.array([0.3, 20.0]), jnp.asarray(0.01))
    assert float(fix.heading_sigma) == float(params.sigma_heading_rad)


def test_route_at_interpolates_and_extends_past_the_end():
    xy = np.array([[0.0, 0.0], [0.0, 10.0]])
    route = grp.prepare_route(xy, 0.5, 0.0, 32)
    p, psi, k = grp.route_at(route, 3.3)
    np.testing.assert_allclose(p, [0.0, 3.3], atol=1e-5)
    p, psi, k = grp.route_at(route, 14.0)  # 4 m beyond the end, straight on
    np.testing.assert_allclose(p, [0.0, 14.0], atol=1e-5)
    p, _, _ = grp.route_at(route, -2.0)
    np.testing.assert_allclose(p, [0.0, 0.0], atol=1e-6)


# --- alignment -----------------------------------------------------------------------


def test_alignment_round_trip_and_recovery(rng):
    with jax.enable_x64(True):
        theta, scale = rng.uniform(-np.pi, np.pi), rng.uniform(0.5, 2.0)
        al = grp.GroundAlignment.from_start(rng.normal(size=2), 0.3, rng.normal(size=2) * 5, 0.3 + theta, scale)
        p = jnp.asarray(rng.normal(size=(30, 2)) * 20)
        np.testing.assert_allclose(al.apply_inverse(al.apply(p)), p, atol=1e-10)
        # rotate_ground raises the heading by theta
        h = rng.uniform(-np.pi, np.pi)
        u = grp.rotate_ground(theta, jnp.asarray([np.sin(h), np.cos(h)]))
        np.testing.assert_allclose(float(jnp.arctan2(u[0], u[1])), math.remainder(h + theta, 2 * np.pi), atol=1e-12)
        # recovery: a world route moved by a known similarity is mapped back by the alignment
        a = np.linspace(0, 2, 50)
        world = np.stack([5 * a**2, 30 * a], 1) + np.array([2.0, -1.0])
        true = grp.GroundAlignment(jnp.asarray(-0.7), jnp.asarray([2.0, -1.0]), jnp.asarray([100.0, 40.0]), jnp.log(jnp.asarray(1.0 / scale)))
        local = np.asarray(true.apply(jnp.asarray(world)))
        h_local, moved = grp.initial_heading(jnp.asarray(local), 10.0 / scale)  # the same chord
        h_world, _ = grp.initial_heading(jnp.asarray(world), 10.0)
        assert bool(moved)
        back = grp.GroundAlignment.from_start(local[0], h_local, world[0], h_world, scale)
        np.testing.assert_allclose(back.apply(jnp.asarray(local)), world, atol=1e-9)
        route = grp.prepare_route(local, 0.5, 0.0, 1024, dtype=jnp.float64)
        aligned = grp.align_route(route, back)
        n = int(aligned.count)
        np.testing.assert_allclose(aligned.points[0], world[0], atol=1e-9)
        np.testing.assert_allclose(aligned.s[n - 1], np.sum(np.linalg.norm(np.diff(world, axis=0), axis=1)), rtol=1e-3)
        np.testing.assert_allclose(float(aligned.heading[0]), np.arctan2(*(world[1] - world[0])), atol=2e-3)


def test_initial_heading_of_vo_positions():
    # the vehicle drives along heading 0.2 rad with a wiggle; first point beyond 10 m
    s = np.linspace(0, 30, 61)
    xy = np.stack([s * np.sin(0.2), s * np.cos(0.2)], 1) + 0.05 * np.sin(s)[:, None] * np.array([[1.0, 0.0]])
    initial_heading = jax.jit(grp.initial_heading)
    h, moved = initial_heading(jnp.asarray(xy), 10.0)
    assert bool(moved) and abs(float(h) - 0.2) < 0.01
    h, moved = initial_heading(jnp.zeros((61, 2)), 10.0)
    assert not bool(moved) and float(h) == 0.0


def test_kitti_route_aligns_to_ground_truth(shared_data):
    """Real data: the coarse road polyline, aligned at the start, runs along the GT drive."""
    clip = shared_data / "kitti_clip"
    loaded = grp.load_route_for_sequence(clip / "route.geojson", None, grp.GrpConfig())
    P = np.loadtxt(clip / "poses.txt").reshape(-1, 3, 4)
    xz = P[:, [0, 2], 3]
    n = int(loaded.route.count)
    pts = np.asarray(loaded.route.points[:n])
    d = np.min(np.linalg.norm(xz[:, None] - pts[None], axis=-1), axis=1)
    print("GT to aligned route: max %.3f m, mean %.3f m" % (d.max(), d.mean()))
    assert d.max() < 1.0
    # geo link round trip, and the start maps to the world origin
    ll = grp.read_route_latlon(clip / "route.geojson")
    np.testing.assert_allclose(loaded.geo.world_to_latlon(loaded.geo.latlon_to_world(ll)), ll, atol=1e-10)
    np.testing.assert_allclose(loaded.geo.latlon_to_world(ll[:1]), 0.0, atol=1e-6)


# --- start checks ------------------------------------------------------------------------


def _geojson(tmp_path, ll, name="route.geojson", swap=False):
    coords = [[a, b] if swap else [b, a] for a, b in ll]
    return _write(tmp_path, name, json.dumps({"type": "LineString", "coordinates": coords}))


def test_route_start_distance_check_and_fallback(tmp_path):
    g = Geod(ellps="WGS84")
    ll = _straight_latlon(n=6, step_m=30.0, bearing_deg=90.0)
    p = _geojson(tmp_path, ll)
    cfg = grp.GrpConfig()
    # a start 8 m south of the route start: accepted, the route keeps its offset
    lon, lat, _ = g.fwd(KARLSRUHE[1], KARLSRUHE[0], 180.0, 8.0)
    loaded = grp.load_route_for_sequence(p, (lat, lon), cfg)
    assert abs(loaded.geo.start_distance_m - 8.0) < 1e-6
    # the start pose (world origin) is 8 m from the route start after alignment, and the
    # route heads along the vehicle's heading (0)
    assert abs(float(jnp.linalg.norm(loaded.route.points[0])) - 8.0) < 0.01
    assert abs(float(loaded.route.heading[0])) < 0.01
    # 120 m away: an error naming the distance, or None with a warning under the fallback
    lon, lat, _ = g.fwd(KARLSRUHE[1], KARLSRUHE[0], 180.0, 120.0)
    with pytest.raises(JaxlocError, match=r"120\.0 m .*--route-fallback"):
        grp.load_route_for_sequence(p, (lat, lon), cfg)
    with pytest.warns(UserWarning, match="running without the route"):
        assert grp.load_route_for_sequence(p, (lat, lon), cfg, fallback=True) is None


def test_swapped_geojson_is_reported(tmp_path):
    ll = _straight_latlon(n=4, step_m=30.0, bearing_deg=45.0)
    p = _geojson(tmp_path, ll, swap=True)  # [lat, lon] written: 49° N read as longitude
    with pytest.raises(JaxlocError, match="swapped") as e:
        grp.load_route_for_sequence(p, KARLSRUHE, grp.GrpConfig(), fallback=True)
    assert "km" in e.value.problem


def test_start_pose_alignment_with_nonidentity_start(tmp_path):
    ll = _straight_latlon(n=6, step_m=30.0, bearing_deg=200.0)
    p = _geojson(tmp_path, ll)
    T0 = jaxlie.SE3.from_rotation_and_translation(jaxlie.SO3.from_y_radians(0.5), jnp.array([3.0, 1.2, -4.0]))
    loaded = grp.load_route_for_sequence(p, T0, grp.GrpConfig())
    r = loaded.route
    np.testing.assert_allclose(r.points[0], [3.0, -4.0], atol=1e-4)
    np.testing.assert_allclose(float(r.heading[0]), 0.5, atol=1e-3)
    n = int(r.count)
    np.testing.assert_allclose(float(r.s[n - 1]), 150.0, rtol=1e-4)


def test_grp_config_from_yaml_and_validation(tmp_path):
    from jaxloc.config import load_config

    p = _write(tmp_path, "grp.yaml", "spacing_m: 0.25\nconservative: true\nheading_tol_deg: 2\n")
    cfg = load_config(grp.GrpConfig, p)
    assert cfg.spacing_m == 0.25 and cfg.conservative and cfg.heading_tol_deg == 2.0
    params = cfg.to_params()
    assert float(params.heading_tol_rad) == pytest.approx(math.radians(2.0))
    assert bool(params.conservative) and params.cgrp_factor.dtype == jnp.float32
    with pytest.raises(JaxlocError, match="unknown key"):
        load_config(grp.GrpConfig, _write(tmp_path, "bad.yaml", "spacing: 0.5\n"))
    with pytest.raises(JaxlocError, match="spacing_m"):
        load_config(grp.GrpConfig, _write(tmp_path, "bad2.yaml", "spacing_m: 0\n"))
    with pytest.raises(JaxlocError, match="polyline_precision"):
        load_config(grp.GrpConfig, _write(tmp_path, "bad3.yaml", "polyline_precision: 7\n"))
