"""`jaxloc blur`: per-frame CSV, mean on the last stdout line, one-line errors."""

import csv
import math

import cv2
import numpy as np
import pytest

from jaxloc import image as im
from jaxloc.cli.main import main


def _write_seq(root, n=4, h=64, w=96, seed=0):
    """A KITTI-layout folder whose frames get blurrier with the index."""
    rng = np.random.default_rng(seed)
    base = np.zeros((h, w), np.float32)
    for _ in range(25):
        u, v = rng.integers(0, w - 10), rng.integers(0, h - 10)
        base[v : v + rng.integers(4, 20), u : u + rng.integers(4, 30)] = rng.uniform(0.2, 1.0)
    frames = []
    for d in ("image_0", "image_1"):
        (root / d).mkdir(parents=True)
    for k in range(n):
        img = base if k == 0 else cv2.GaussianBlur(base, (0, 0), 0.8 * k)
        img8 = np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)
        frames.append(img8)
        cv2.imwrite(str(root / "image_0" / f"{k:06d}.png"), img8)
        cv2.imwrite(str(root / "image_1" / f"{k:06d}.png"), np.roll(img8, -3, axis=1))
    fx = 50.0
    P0 = f"{fx} 0 {w / 2 - 0.5} 0 0 {fx} {h / 2 - 0.5} 0 0 0 1 0"
    P1 = f"{fx} 0 {w / 2 - 0.5} {-fx * 0.5} 0 {fx} {h / 2 - 0.5} 0 0 0 1 0"
    (root / "calib.txt").write_text(f"P0: {P0}\nP1: {P1}\n")
    (root / "times.txt").write_text("".join(f"{0.1 * k:.6e}\n" for k in range(n)))
    return frames


def test_blur_cli_writes_csv_and_prints_mean(tmp_path, capsys):
    frames = _write_seq(tmp_path / "seq")
    out = tmp_path / "out" / "blur.csv"
    assert main(["blur", str(tmp_path / "seq"), "--out", str(out)]) == 0
    stdout = capsys.readouterr().out.strip().splitlines()
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["frame", "time", "blur_extent", "per"]
    assert [int(r["frame"]) for r in rows] == [0, 1, 2, 3]
    np.testing.assert_allclose([float(r["time"]) for r in rows], [0.0, 0.1, 0.2, 0.3], atol=1e-9)
    # the same frames, read with OpenCV here, scored directly
    ref = im.blur_index_frames([f.astype(np.float32) / 255.0 for f in frames])
    got = np.array([float(r["blur_extent"]) for r in rows])
    np.testing.assert_allclose(got, ref.blur_extent, atol=1e-6)
    np.testing.assert_allclose([float(r["per"]) for r in rows], ref.per, atol=1e-6, equal_nan=True)
    assert got[0] < got[-1]  # blurrier frames score higher
    assert float(stdout[-1]) == pytest.approx(np.nanmean(got), abs=1e-6)


def test_blur_cli_stride_and_right_camera(tmp_path, capsys):
    frames = _write_seq(tmp_path / "seq")
    out = tmp_path / "b.csv"
    assert main(["blur", str(tmp_path / "seq"), "--out", str(out), "--stride", "2", "--camera", "right"]) == 0
    mean = float(capsys.readouterr().out.strip().splitlines()[-1])
    rows = list(csv.DictReader(open(out, newline="")))
    assert [int(r["frame"]) for r in rows] == [0, 2]
    right = [np.roll(frames[k], -3, axis=1).astype(np.float32) / 255.0 for k in (0, 2)]
    ref = im.blur_index_frames(right).blur_extent
    np.testing.assert_allclose([float(r["blur_extent"]) for r in rows], ref, atol=1e-6)
    assert mean == pytest.approx(np.nanmean(ref), abs=1e-6)


def test_blur_cli_undefined_frames_are_nan(tmp_path, capsys):
    root = tmp_path / "flat"
    _write_seq(root, n=2)
    for d in ("image_0", "image_1"):
        for k in range(2):
            cv2.imwrite(str(root / d / f"{k:06d}.png"), np.full((64, 96), 128, np.uint8))
    out = tmp_path / "flat.csv"
    assert main(["blur", str(root), "--out", str(out)]) == 0
    assert math.isnan(float(capsys.readouterr().out.strip().splitlines()[-1]))
    assert all(r["blur_extent"] == "nan" for r in csv.DictReader(open(out, newline="")))


def test_blur_cli_errors(tmp_path, capsys):
    assert main(["blur", str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("jaxloc: error: ") and "missing" in err[0]
    _write_seq(tmp_path / "seq", n=2)
    assert main(["blur", str(tmp_path / "seq"), "--threshold", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "threshold" in err[0]
    tiny = tmp_path / "tiny"
    _write_seq(tiny, n=1, h=12, w=40)
    assert main(["blur", str(tiny)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "too small" in err[0]
