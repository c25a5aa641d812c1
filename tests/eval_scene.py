"""A tiny geo-referenced sequence folder from the analytic world of slam_scene (exact
oracle depth, a right turn), for the evaluation and sweep tests."""

from __future__ import annotations

import json
import pathlib

import numpy as np
import pyproj

from jaxloc import geometry as g
from jaxloc.data import SequenceWriter
from jaxloc.slam import write_depth

from slam_scene import drive, scene_invdepth, textures

H, W, N, FPS = 64, 192, 40, 16.0
LAT0, LON0 = 1.3521, 103.8198  # Singapore


def write_scene(out: pathlib.Path) -> pathlib.Path:
    rig = g.StereoRig(g.Pinhole(160.0, 160.0, W / 2 - 0.5, H / 2 - 0.5), 0.24, H, W)
    poses = drive(N, FPS)
    left, right = textures(N, H, W)
    (out / "depth_0").mkdir(parents=True, exist_ok=True)
    with SequenceWriter(out, rig, meta={"preset": "heavy_rain", "start_latlon": [LAT0, LON0]}) as w:
        for k, T in enumerate(poses):
            w.add(left[k], right[k], k / FPS, np.asarray(T.as_matrix(), np.float64))
            inv = scene_invdepth(T, rig.cam, H, W)
            write_depth(out / "depth_0" / f"{k:06d}.png", np.where(inv > 0, 1.0 / np.maximum(inv, 1e-9), 0.0))
    # route = the driven centreline extended 30 m, east = x, north = z (compass headings)
    xz = np.array([[float(T.translation()[0]), float(T.translation()[2])] for T in drive(N + 40, FPS)])
    tm = pyproj.Transformer.from_crs(
        pyproj.CRS.from_proj4(f"+proj=tmerc +lat_0={LAT0} +lon_0={LON0} +k=1 +x_0=0 +y_0=0 +ellps=WGS84 +units=m"),
        pyproj.CRS.from_epsg(4326), always_xy=True,
    )  # fmt: skip
    lon, lat = tm.transform(xz[:, 0], xz[:, 1])
    geo = {"type": "LineString", "coordinates": [[float(a), float(b)] for a, b in zip(lon, lat)]}
    (out / "route.geojson").write_text(json.dumps(geo))
    return out
