"""`jaxloc run` end to end on a small synthetic sequence folder (oracle source), the GRP
against the constant-velocity model at a turn, and the run command's one-line errors.

The folder is written from the analytic world of ``slam_scene`` (images, depth_0/,
calib, times, poses, route.geojson), at the same resolution and frontend settings as
``test_slam`` so the compiled scan is shared.
"""

from __future__ import annotations

import json
import pathlib
import sys

import jax.numpy as jnp
import jaxlie
import numpy as np
import pytest

from jaxloc import geometry as g
from jaxloc.cli.main import main
from jaxloc.data import SequenceWriter, read_tum
from jaxloc.grp import LocalProjection
from jaxloc.slam import write_depth

from slam_scene import drive, scene_invdepth, textures, write_oracle_config

H, W, N, FPS = 64, 192, 60, 16.0
ORIGIN = (51.7520, -1.2577)


def _config(tmp: pathlib.Path, name: str, grp: bool, threshold: float = 0.6, **extra) -> pathlib.Path:
    return write_oracle_config(tmp, name, H, W, grp, threshold, **extra)


def _route_geojson(poses, offset_m: float = 1.5) -> dict:
    """The drive's centreline 1.5 m to the left, vertices at the corners (like a router)."""
    xz = np.array([[float(T.translation()[0]), float(T.translation()[2])] for T in poses])
    # straight to the turn, a few vertices along the arc, then straight on past the end
    r = 12.0 + offset_m
    arc = [(12.0 - r * np.cos(a), 15.0 + r * np.sin(a)) for a in np.linspace(0, np.pi / 2, 7)]
    pts = np.array([(-offset_m, 0.0)] + arc + [(xz[-1, 0] + 30.0, 15.0 + r)])
    ll = LocalProjection(*ORIGIN).to_latlon(pts)  # world (x, z) = (east, north) at the start
    return {"type": "LineString", "coordinates": [[float(lo), float(la)] for la, lo in ll]}


@pytest.fixture(scope="module")
def seq_dir(tmp_path_factory) -> pathlib.Path:
    out = tmp_path_factory.mktemp("seq") / "analytic"
    rig = g.StereoRig(g.Pinhole(160.0, 160.0, W / 2 - 0.5, H / 2 - 0.5), 0.24, H, W)
    poses = drive(N, FPS, braking=True)
    left, right = textures(N, H, W)
    with SequenceWriter(out, rig, meta={"start_latlon": list(ORIGIN)}) as wr:
        for k, T in enumerate(poses):
            wr.add(left[k], right[k], k / FPS, np.asarray(T.as_matrix(), np.float64))
    (out / "depth_0").mkdir()
    for k, T in enumerate(poses):
        inv = scene_invdepth(T, rig.cam, H, W)
        write_depth(out / "depth_0" / f"{k:06d}.png", np.where(inv > 0, 1.0 / np.maximum(inv, 1e-9), 0.0))
    (out / "route.geojson").write_text(json.dumps(_route_geojson(poses)))
    return out


def test_run_writes_the_contract(seq_dir, tmp_path, capsys):
    cfg = _config(tmp_path, "MDS", grp=False)
    out = tmp_path / "out"
    assert main(["run", str(seq_dir), "--config", str(cfg), "--out", str(out), "--no-progress"]) == 0
    summary = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    traj = read_tum(out / "trajectory.tum")
    assert len(traj.timestamps) == N  # a row per input frame
    np.testing.assert_allclose(traj.timestamps, np.arange(N) / FPS, atol=1e-6)
    m = json.loads((out / "metrics.json").read_text())
    for key in ("ate_m", "ate_2d_m", "rpe_m", "frames", "keyframes", "ms_per_frame", "compile_s", "method", "config"):
        assert key in m, key
    assert m["frames"] == N and m["method"] == "MDS" and summary["ate_m"] == m["ate_m"]
    assert m["ate_m"] < 0.01  # exact correspondences
    assert (out / "trajectory.png").stat().st_size > 1000
    assert not (out / "trajectory.tum.partial").exists()
    rows = (out / "frames.csv").read_text().splitlines()
    assert len(rows) == N + 1 and rows[0].startswith("frame,t,is_keyframe")
    assert not (out / "trajectory.geojson").exists()  # no route without the GRP


def test_grp_beats_constant_velocity_at_the_turn(seq_dir, tmp_path):
    """With exact correspondences, the route-anticipated keyframe poses at the turn are
    closer to the truth than the constant-velocity predictions at the same keyframes."""
    gt = drive(N, FPS, braking=True)
    res = {}
    for name, on in (("cv", False), ("grp", True)):
        cfg = _config(tmp_path, name, grp=on, threshold=1.2)
        out = tmp_path / name
        assert main(["run", str(seq_dir), "--config", str(cfg), "--out", str(out), "--no-progress"]) == 0
        res[name] = (out, [r.split(",") for r in (out / "frames.csv").read_text().splitlines()[1:]])
    assert (res["grp"][0] / "trajectory.geojson").exists()
    geo = json.loads((res["grp"][0] / "trajectory.geojson").read_text())
    lon, lat = geo["features"][0]["geometry"]["coordinates"][0]
    assert abs(lat - ORIGIN[0]) < 1e-4 and abs(lon - ORIGIN[1]) < 1e-4  # starts at the start

    # predicted poses are not in frames.csv: re-run the step's anticipation from the outputs
    from jaxloc import slam
    from jaxloc.slam import open_for_method, resolve_route

    preds = {}
    for name, on in (("cv", False), ("grp", True)):
        cfg = slam.load_method_config(_config(tmp_path, name, grp=on, threshold=1.2))
        seq = open_for_method(seq_dir, cfg)
        loaded = resolve_route(seq, cfg)
        r = slam.run_sequence(seq, cfg, loaded.route if loaded else None)
        preds[name] = r.outputs
    used = preds["grp"]["used_grp"] & preds["grp"]["is_keyframe"] & preds["cv"]["is_keyframe"]
    assert used.sum() >= 3, "the GRP should predict at the turn's keyframes"

    def err(o):
        T = jaxlie.SE3(jnp.asarray(o["T_predicted"][used]))
        ref = jnp.stack([gt[k].translation() for k in np.flatnonzero(used)])
        return np.linalg.norm(np.asarray(T.translation() - ref), axis=1)

    e_grp, e_cv = err(preds["grp"]), err(preds["cv"])
    print("GRP", e_grp.round(3), "CV", e_cv.round(3))
    assert e_grp.mean() < e_cv.mean()


def test_run_errors_are_one_line(seq_dir, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: X\nfrontend:\n  bufer_size: 3\n")
    assert main(["run", str(seq_dir), "--config", str(bad)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"jaxloc: error: {bad}") and "bufer_size" in err[0]

    assert main(["run", str(seq_dir), "--config", str(tmp_path / "missing.yaml")]) == 2
    assert "config file not found" in capsys.readouterr().err

    empty = tmp_path / "empty_seq"
    empty.mkdir()
    assert main(["run", str(empty), "--config", str(_config(tmp_path, "MDS", grp=False))]) == 2
    assert capsys.readouterr().err.startswith(f"jaxloc: error: {empty}")

    # a GRP config on a sequence without a route: an error, or MDS with --route-fallback
    no_route = tmp_path / "no_route"
    no_route.mkdir()
    for item in seq_dir.iterdir():
        if item.name != "route.geojson":
            (no_route / item.name).symlink_to(item)
    cfg = _config(tmp_path, "GRP", grp=True)
    assert main(["run", str(no_route), "--config", str(cfg), "--max-frames", "5"]) == 2
    assert "no route" in capsys.readouterr().err

    far = tmp_path / "far.geojson"
    far.write_text(json.dumps({"type": "LineString", "coordinates": [[-1.2577, 51.7620], [-1.2577, 51.7700]]}))
    assert main(["run", str(seq_dir), "--config", str(cfg), "--route", str(far), "--max-frames", "5"]) == 2
    e = capsys.readouterr().err
    assert e.startswith(f"jaxloc: error: {far}") and len(e.strip().splitlines()) == 1

    # a route given to a config that uses none: a bad file is still an error, a good one a warning
    mds = _config(tmp_path, "MDS", grp=False)
    bad = tmp_path / "bad.geojson"
    bad.write_text('{"type": "LineString", "coordinates": [[-1.2577]]}')
    assert main(["run", str(seq_dir), "--config", str(mds), "--route", str(bad), "--max-frames", "3", "--out", str(tmp_path / "r0")]) == 2
    e = capsys.readouterr().err
    assert e.startswith(f"jaxloc: error: {bad}") and len(e.strip().splitlines()) == 1, e
    good = seq_dir / "route.geojson"
    argv = ["run", str(seq_dir), "--config", str(mds), "--route", str(good), "--max-frames", "3", "--no-progress", "--out", str(tmp_path / "r1")]
    assert main(argv) == 0
    warned = [line for line in capsys.readouterr().err.splitlines() if line.startswith("jaxloc: warning:")]
    assert warned == [f"jaxloc: warning: {good}: the config uses no route (GRP anticipation and the route prior are off); the route is not used"]
    assert not (tmp_path / "r1" / "trajectory.geojson").exists()


def _rrd_rows(path: pathlib.Path) -> tuple[dict, dict]:
    """{entity path: temporal row count} and {entity path: last temporal chunk's record
    batch}, read back with Rerun's own chunk reader."""
    import rerun as rr

    rows: dict = {}
    batches: dict = {}
    for ch in rr.chunk.RrdReader(path).stream():
        key = ch.entity_path.lstrip("/")
        if ch.is_static:
            rows.setdefault(key, 0)
            continue
        rows[key] = rows.get(key, 0) + ch.num_rows
        batches.setdefault(key, []).append(ch.to_record_batch())
    return rows, batches


def test_run_logs_a_rerun_recording(seq_dir, tmp_path, capsys):
    rr = pytest.importorskip("rerun", reason="the Rerun log needs jaxloc[viz] (rerun-sdk)")
    if not hasattr(rr, "chunk"):
        pytest.skip("reading an .rrd back needs rerun-sdk with rerun.chunk (>= 0.46)")
    cfg = _config(tmp_path, "grp", grp=True, threshold=1.2)  # the GRP test's config: compiled once
    out, rrd = tmp_path / "out", tmp_path / "run.rrd"
    assert main(["run", str(seq_dir), "--config", str(cfg), "--out", str(out), "--no-progress", "--rerun", str(rrd)]) == 0
    assert not rrd.with_name(rrd.name + ".partial").exists()
    rows, batches = _rrd_rows(rrd)
    frames = np.genfromtxt(out / "frames.csv", delimiter=",", names=True)
    chunks = -(-N // 20)  # chunk: 20 in the config
    print({k: v for k, v in sorted(rows.items())})
    from jaxloc.viz import ENTITY_PATHS

    assert set(ENTITY_PATHS) <= set(rows)
    for k in ("world/camera", "world/camera/image", "world/estimate", "world/ground_truth", "plots/confidence",
              "plots/threshold", "plots/flow", "flags/keyframe", "flags/used_grp", "flags/replaced"):  # fmt: skip
        assert rows[k] == N, k
    assert rows["world/route"] == 0  # static only
    assert rows["world/keyframes"] == rows["world/keyframe_depth"] == chunks
    assert rows["events"] == int(frames["used_grp"].sum() + frames["replaced"].sum()) > 0
    conf = np.concatenate([b.column("Scalars:scalars").to_numpy(zero_copy_only=False) for b in batches["plots/confidence"]])
    np.testing.assert_allclose(np.concatenate(conf), frames["confidence"], rtol=1e-5, atol=1e-6)
    grp = np.concatenate([np.concatenate(b.column("Scalars:scalars").to_numpy(zero_copy_only=False)) for b in batches["flags/used_grp"]])
    np.testing.assert_array_equal(grp > 0.5, frames["used_grp"] > 0)
    last = batches["world/camera"][-1].column("Transform3D:translation").to_pylist()[-1][0]
    np.testing.assert_allclose(last, read_tum(out / "trajectory.tum").positions[-1], atol=1e-5)
    # the keyframe window at the end: as many poses as the buffer held, 2 m optical axes
    names = batches["world/keyframes"][-1].schema.names
    origins = np.asarray(batches["world/keyframes"][-1].column(next(n for n in names if n.endswith(":origins"))).to_pylist()[-1])
    vectors = np.asarray(batches["world/keyframes"][-1].column(next(n for n in names if n.endswith(":vectors"))).to_pylist()[-1])
    assert len(origins) == int(frames["n_buffer"][-1]) and np.allclose(np.linalg.norm(vectors, axis=1), 2.0, atol=1e-4)
    # depth points sit in front of their keyframe: inside the drive's neighbourhood
    pts = np.asarray(batches["world/keyframe_depth"][-1].column("Points3D:positions").to_pylist()[-1])
    assert len(pts) > 50 and np.isfinite(pts).all()
    # the recording opens with its own layout: a blueprint store of the same application
    # whose views look at the world, the image, the three series groups and the events
    reader = rr.chunk.RrdReader(rrd)
    (rec,), (bp,) = reader.recordings(), reader.blueprints()
    assert rec.application_id == bp.application_id == "jaxloc"
    origins = []
    for ch in reader.stream(store=bp):
        b = ch.to_record_batch()
        if "ViewBlueprint:space_origin" in b.schema.names:
            origins += [o[0] for o in b.column("ViewBlueprint:space_origin").to_pylist()]
    assert sorted(origins) == ["events", "flags", "plots", "plots", "world", "world/camera/image"]


def _vulkan_device() -> bool:
    """A Vulkan driver is installed (a GPU's, or Mesa's software llvmpipe): the viewer draws through it."""
    return any(any(pathlib.Path(d).glob("*.json")) for d in ("/usr/share/vulkan/icd.d", "/etc/vulkan/icd.d"))


@pytest.mark.skipif(not _vulkan_device(), reason="Rerun's viewer draws through Vulkan (no driver; Debian: mesa-vulkan-drivers)")
def test_a_recording_screenshots_in_rerun_s_viewer(tmp_path, capfd, monkeypatch):
    """eval/rerun_screenshot.py on a small recording: a PNG of the viewer's size at the
    last frame, its image view showing the logged image; bad input is one line, exit 2
    (the viewer's own stderr included: capfd reads the file descriptors)."""
    rr = pytest.importorskip("rerun", reason="the Rerun log needs jaxloc[viz] (rerun-sdk)")
    import cv2

    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "eval"))
    import rerun_screenshot

    from jaxloc.viz import rerun_blueprint

    rrd = tmp_path / "small.rrd"
    rec = rr.RecordingStream("jaxloc")
    rec.save(str(rrd), default_blueprint=rerun_blueprint())
    stripes = np.zeros((48, 160), np.uint8)
    stripes[:, ::16] = 255  # vertical white lines every 16 px on black
    for k in range(5):
        rec.set_time("frame", sequence=k)
        rec.log("world/camera/image", rr.Image(stripes if k == 4 else np.zeros_like(stripes)))
        rec.log("plots/confidence", rr.Scalars(0.05 + 0.01 * k))
    rec.flush()
    rec.disconnect()
    out, first = tmp_path / "shot.png", tmp_path / "first.png"
    assert rerun_screenshot.main([str(rrd), "--out", str(out), "--width", "800", "--height", "500"]) == 0
    assert "frame 4" in capfd.readouterr().out
    assert rerun_screenshot.main([str(rrd), "--out", str(first), "--frame", "0", "--width", "800", "--height", "500"]) == 0
    shot, black = (cv2.imread(str(f), cv2.IMREAD_GRAYSCALE) for f in (out, first))
    assert shot.shape[1] in (800, 1600) and shot.shape[0] * 8 == shot.shape[1] * 5  # points, or pixels at 2x
    # at frame 4 the image view shows the stripes, at frame 0 the black image: the right
    # column gains white pixels, at least a tenth of a stripe image's white share of a
    # 1/5-height panel (the rest of the viewer is the same in both)
    white = [(img[:, img.shape[1] * 3 // 5 :] > 200).sum() for img in (shot, black)]
    panel = shot.shape[0] // 5 * (shot.shape[1] * 2 // 5)
    assert white[0] - white[1] > 0.1 * panel / 16, white
    missing = tmp_path / "missing.rrd"
    assert rerun_screenshot.main([str(missing), "--out", str(out)]) == 2
    err = capfd.readouterr().err
    assert err.startswith(f"jaxloc: error: {missing}: no such recording") and len(err.strip().splitlines()) == 1
    assert rerun_screenshot.main([str(rrd), "--out", str(out), "--frame", "9"]) == 2
    assert "outside the recording's 0..4" in capfd.readouterr().err
    monkeypatch.delenv("DISPLAY", raising=False)
    assert rerun_screenshot.main([str(rrd), "--out", str(out), "--windowed"]) == 2
    assert capfd.readouterr().err.startswith("jaxloc: error: --windowed: no DISPLAY")


def test_a_machine_without_a_vulkan_device_gets_one_line_from_the_screenshot(tmp_path, capfd, monkeypatch):
    """No Vulkan device (the loader pointed at a driver list that does not exist, so this
    runs on any machine): the viewer panics at start with a Rust backtrace on the stderr
    it inherits; the script reports it in one line, exit 2, and writes nothing."""
    rr = pytest.importorskip("rerun", reason="the Rerun log needs jaxloc[viz] (rerun-sdk)")
    sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1] / "eval"))
    import rerun_screenshot

    rrd = tmp_path / "small.rrd"
    rec = rr.RecordingStream("jaxloc")
    rec.save(str(rrd))
    rec.set_time("frame", sequence=0)
    rec.log("plots/confidence", rr.Scalars(0.05))
    rec.flush()
    rec.disconnect()
    monkeypatch.setenv("VK_ICD_FILENAMES", str(tmp_path / "no_icd.json"))
    monkeypatch.setenv("VK_DRIVER_FILES", str(tmp_path / "no_icd.json"))
    none = tmp_path / "none.png"
    assert rerun_screenshot.main([str(rrd), "--out", str(none), "--width", "400", "--height", "300"]) == 2
    err = capfd.readouterr().err
    assert err.startswith("jaxloc: error: rerun: the headless viewer exited before opening the recording") and len(err.strip().splitlines()) == 1, err
    assert not none.exists()
