"""`jaxloc weather`: rain on a recorded sequence — layout, ground truth kept, determinism,
and refusing to overwrite."""

from __future__ import annotations

import json

import cv2
import numpy as np

from jaxloc.cli.main import main


def _scene(tmp_path):
    from eval_scene import write_scene

    return write_scene(tmp_path / "scene")


def _digest(folder) -> dict[str, bytes]:
    return {p.relative_to(folder).as_posix(): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file() and p.name != "meta.json"}


def test_weather_keeps_the_sequence_and_rains_on_it(tmp_path, capsys):
    seq = _scene(tmp_path)
    out = tmp_path / "rain"
    assert main(["weather", str(seq), "--preset", "heavy_rain", "--seed", "3", "--out", str(out), "--max-frames", "6"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["frames"] == 6
    # the rig, the clock, the ground truth and the route are the input's
    assert (out / "calib.txt").read_text() == (seq / "calib.txt").read_text()
    np.testing.assert_allclose(np.loadtxt(out / "times.txt"), np.loadtxt(seq / "times.txt")[:6])
    np.testing.assert_allclose(np.loadtxt(out / "poses.txt"), np.loadtxt(seq / "poses.txt")[:6], atol=1e-12)
    assert (out / "route.geojson").read_bytes() == (seq / "route.geojson").read_bytes()
    meta = json.loads((out / "meta.json").read_text())
    assert meta["weather"] == {"preset": "heavy_rain", "seed": 3, "source": str(seq)}
    # both cameras are corrupted, frame by frame
    for cam in ("image_0", "image_1"):
        a = cv2.imread(str(seq / cam / "000002.png"), cv2.IMREAD_GRAYSCALE).astype(float)
        b = cv2.imread(str(out / cam / "000002.png"), cv2.IMREAD_GRAYSCALE).astype(float)
        assert a.shape == b.shape and np.abs(a - b).mean() > 5.0
    assert len(list((out / "image_0").glob("*.png"))) == 6


def test_weather_is_deterministic_by_seed_and_refuses_to_overwrite(tmp_path, capsys):
    seq = _scene(tmp_path)
    args = ["weather", str(seq), "--preset", "light_rain", "--max-frames", "3"]
    for name, seed in (("a", "1"), ("b", "1"), ("c", "2")):
        assert main([*args, "--seed", seed, "--out", str(tmp_path / name)]) == 0
    assert _digest(tmp_path / "a") == _digest(tmp_path / "b")
    assert _digest(tmp_path / "a")["image_0/000001.png"] != _digest(tmp_path / "c")["image_0/000001.png"]
    capsys.readouterr()
    assert main([*args, "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"jaxloc: error: {tmp_path / 'a'}: ") and "empty" in err[0]
