"""`jaxloc synth`: the sequence format, byte-identical output, meta for geo-referencing, errors.

Renders at 48×160 with the small city (configs/synth_small.yaml), sharing the compiled
renderer with tests/test_synth.py.
"""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pytest

from jaxloc import synth
from jaxloc.cli.main import main
from jaxloc.data import open_sequence

ROOT = pathlib.Path(__file__).resolve().parents[1]
ARGS = ["--frames", "3", "--seed", "4", "--height", "48", "--width", "160", "--config", str(ROOT / "configs/synth_small.yaml"), "--no-progress"]


@pytest.fixture(scope="module")
def two_runs(tmp_path_factory):
    base = tmp_path_factory.mktemp("synth")
    print("seed=4")
    for name in ("a", "b"):
        assert main(["synth", str(base / name), "--preset", "heavy_rain", *ARGS]) == 0
    return base / "a", base / "b"


def test_writes_the_sequence_format_byte_identically(two_runs):
    a, b = two_runs
    files = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    names = {str(p) for p in files}
    for need in ("calib.txt", "times.txt", "poses.txt", "meta.json", "route.geojson", "route.gpx",
                 "image_0/000000.png", "image_1/000002.png", "depth_0/000001.png"):
        assert need in names, need
    for p in files:
        assert (a / p).read_bytes() == (b / p).read_bytes(), p
    seq = open_sequence(a)
    assert len(seq) == 3 and seq.height == 48 and seq.width == 160
    assert abs(float(seq.rig.baseline) - 0.24) < 1e-6  # float32 rig
    np.testing.assert_allclose(seq.poses[0], np.eye(4), atol=1e-12)
    np.testing.assert_allclose(np.diff(seq.times), 1 / 16, atol=1e-9)


def test_meta_geo_references_the_world_frame(two_runs):
    a, _ = two_runs
    meta = json.loads((a / "meta.json").read_text())
    assert meta["preset"] == "heavy_rain" and meta["seed"] == 4 and meta["fps"] == 16.0 and not meta["alternate_route"]
    geo = synth.GeoConfig(*meta["origin_latlon"])
    T_map_world = np.asarray(meta["T_map_world"])
    poses = np.loadtxt(a / "poses.txt").reshape(-1, 3, 4)
    # the start position in meta is the first camera's map position, projected
    lonlat0 = synth.map_to_lonlat(T_map_world[:2, 3], geo)
    np.testing.assert_allclose(meta["start_latlon"], [lonlat0[1], lonlat0[0]], atol=1e-8)
    # bearing (clockwise from north) of the initial optical axis
    f = T_map_world[:3, 2]
    assert abs(((np.degrees(np.arctan2(f[0], f[1])) - meta["start_heading_deg"]) + 180) % 360 - 180) < 1e-4
    # the route starts at the vehicle
    route = json.loads((a / "route.geojson").read_text())["features"][0]["geometry"]["coordinates"]
    start_map = synth.lonlat_to_map(np.asarray(route[0]), geo)
    assert np.linalg.norm(start_map - T_map_world[:2, 3]) < 2.5
    assert poses.shape == (3, 3, 4)


def test_alternate_route_is_another_walk_in_the_same_city():
    cfg = synth.SynthConfig(city=synth.CityConfig(blocks_x=4, blocks_y=4))
    main_ = synth.prepare_drive(cfg, 200, 4, "main")
    alt = synth.prepare_drive(cfg, 200, 4, "alt")
    np.testing.assert_array_equal(main_.city.boxes.center, alt.city.boxes.center)
    assert not np.allclose(main_.drive.xy[-1], alt.drive.xy[-1])


def test_errors_are_one_line(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "x"), "--preset", "monsoon", *ARGS]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxloc: error: --preset: unknown weather preset 'monsoon'")
    assert main(["synth", str(tmp_path / "x"), "--frames", "0"]) == 2
    assert "--frames" in capsys.readouterr().err
    bad = tmp_path / "bad.yaml"
    bad.write_text("city:\n  blockz_x: 3\n")
    assert main(["synth", str(tmp_path / "x"), "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "blockz_x" in err[0]
