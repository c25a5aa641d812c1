"""Bad input: every known problem is one line `jaxloc: error: <path>: <problem>`, exit code 2."""

from __future__ import annotations

import numpy as np
import pytest

from data_fixtures import write_kitti_dir, write_robotcar_dir
from jaxloc.cli.main import main
from jaxloc.data import open_sequence
from jaxloc.errors import JaxlocError


def _fails(capsys, argv, path, *phrases) -> str:
    assert main(["info", *map(str, argv)]) == 2
    captured = capsys.readouterr()
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"jaxloc: error: {path}: "), lines[0]
    for p in phrases:
        assert p in lines[0], lines[0]
    assert captured.out == ""
    return lines[0]


@pytest.fixture
def seq_dir(tmp_path):
    return write_kitti_dir(tmp_path / "seq", n=4)


def test_valid_fixture_opens(seq_dir, capsys):
    assert main(["info", str(seq_dir), "--check"]) == 0
    assert "frames      4" in capsys.readouterr().out


def test_nonexistent_path(tmp_path, capsys):
    _fails(capsys, [tmp_path / "nope"], tmp_path / "nope", "no such file or directory")


def test_path_is_a_file(seq_dir, capsys):
    _fails(capsys, [seq_dir / "calib.txt"], seq_dir / "calib.txt", "not a directory")


def test_empty_folder(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    _fails(capsys, [tmp_path / "empty"], tmp_path / "empty", "empty directory")


def test_unknown_layout(tmp_path, capsys):
    d = tmp_path / "odd"
    (d / "pictures").mkdir(parents=True)
    (d / "notes.txt").write_text("hello\n")
    _fails(capsys, [d], d, "unknown sequence layout", "notes.txt")


def test_missing_calib(seq_dir, capsys):
    (seq_dir / "calib.txt").unlink()
    _fails(capsys, [seq_dir], seq_dir / "calib.txt", "missing calibration")


def test_calib_without_right_projection(seq_dir, capsys):
    (seq_dir / "calib.txt").write_text((seq_dir / "calib.txt").read_text().splitlines()[0] + "\n")
    _fails(capsys, [seq_dir], seq_dir / "calib.txt", "no 'P1:' line")


def test_unequal_left_right_counts(seq_dir, capsys):
    (seq_dir / "image_1" / "000003.png").unlink()
    _fails(capsys, [seq_dir], seq_dir / "image_1", "3 right images", "4 left images")


@pytest.mark.parametrize("damage", ["truncate", "garbage", "flip"])
def test_corrupt_png_is_reported_when_read(seq_dir, capfd, damage):
    png = seq_dir / "image_1" / "000002.png"
    data = bytearray(png.read_bytes())
    if damage == "truncate":
        data = data[: len(data) // 2]
    elif damage == "garbage":
        data = bytearray(b"not an image at all")
    else:
        data[len(data) // 2] ^= 0xFF  # one flipped byte inside the image data
    png.write_bytes(bytes(data))
    seq = open_sequence(seq_dir)  # lazy: opening reads no frame but the first
    seq.frame(1)
    with pytest.raises(JaxlocError) as e:
        seq.frame(2)
    assert e.value.path == str(png)
    assert main(["info", str(seq_dir)]) == 0  # without --check no frame is decoded
    capfd.readouterr()
    _fails(capfd, [seq_dir, "--check"], png, "cannot decode image")  # capfd: no libpng noise either


def test_non_monotonic_timestamps(seq_dir, capsys):
    (seq_dir / "times.txt").write_text("0.0\n0.2\n0.1\n0.3\n")
    _fails(capsys, [seq_dir], seq_dir / "times.txt", "non-monotonic", "line 3")


def test_duplicate_timestamps(seq_dir, capsys):
    (seq_dir / "times.txt").write_text("0.0\n0.1\n0.1\n0.3\n")
    _fails(capsys, [seq_dir], seq_dir / "times.txt", "duplicate", "line 3")


def test_times_count_differs_from_images(seq_dir, capsys):
    (seq_dir / "times.txt").write_text("0.0\n0.1\n0.2\n")
    _fails(capsys, [seq_dir], seq_dir / "times.txt", "3 timestamps", "4 images")


def test_poses_count_differs_from_images(seq_dir, capsys):
    rows = (seq_dir / "poses.txt").read_text().splitlines()
    (seq_dir / "poses.txt").write_text("\n".join(rows[:2]) + "\n")
    _fails(capsys, [seq_dir], seq_dir / "poses.txt", "2 poses", "4 images")


def test_image_size_changes(seq_dir, capsys):
    import cv2

    cv2.imwrite(str(seq_dir / "image_0" / "000001.png"), np.zeros((10, 12), np.uint8))
    _fails(capsys, [seq_dir, "--check"], seq_dir / "image_0" / "000001.png", "12x10", "32x24")


def test_bad_selection_options(seq_dir, capsys):
    _fails(capsys, [seq_dir, "--start", "9"], seq_dir, "start frame 9")
    _fails(capsys, [seq_dir, "--stride", "0"], seq_dir, "stride")
    _fails(capsys, [seq_dir, "--size", "0", "10"], seq_dir, "empty")


T0 = 1418381798000000


def _robotcar(tmp_path):
    t = T0 + 62_500 * np.arange(3)
    ins_t = T0 - 20_000 + 20_000 * np.arange(12)
    ins = np.zeros((12, 6))
    ins[:, 0] = 5735000.0 + 0.2 * np.arange(12)
    root = tmp_path / "2014-12-12-10-45-15"
    write_robotcar_dir(root, t, ins_t, ins, h=16, w=16)
    return root, t


def test_robotcar_without_models(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("JAXLOC_ROBOTCAR_MODELS", raising=False)
    root, _ = _robotcar(tmp_path)
    _fails(capsys, [root], root, "camera models not found")


def test_robotcar_unpaired_image(tmp_path, shared_data, capsys):
    root, t = _robotcar(tmp_path)
    (root / "stereo" / "right" / f"{t[1]}.png").unlink()
    models = shared_data / "robotcar_calib" / "models"
    _fails(capsys, [root, "--models-dir", models], root / "stereo" / "right", f"no {t[1]}.png")


def test_robotcar_non_monotonic_timestamps(tmp_path, shared_data, capsys):
    root, t = _robotcar(tmp_path)
    (root / "stereo.timestamps").write_text(f"{t[0]} 1\n{t[2]} 1\n{t[1]} 1\n")
    models = shared_data / "robotcar_calib" / "models"
    _fails(capsys, [root, "--models-dir", models], root / "stereo.timestamps", "non-monotonic")


def test_robotcar_ins_header_missing_columns(tmp_path, shared_data, capsys):
    root, _ = _robotcar(tmp_path)
    ins = root / "gps" / "ins.csv"
    lines = ins.read_text().splitlines()
    ins.write_text("\n".join([lines[0].replace("northing", "north")] + lines[1:]) + "\n")
    models = shared_data / "robotcar_calib" / "models"
    _fails(capsys, [root, "--models-dir", models], ins, "northing")


def test_euroc_non_monotonic_data_csv(tmp_path, shared_data, capsys):
    src = shared_data / "euroc_micro" / "mav0"
    mav = tmp_path / "mav0"
    for cam in ("cam0", "cam1"):
        (mav / cam).mkdir(parents=True)
        (mav / cam / "sensor.yaml").write_text((src / cam / "sensor.yaml").read_text())
        (mav / cam / "data").symlink_to(src / cam / "data")
        lines = (src / cam / "data.csv").read_text().splitlines()
        if cam == "cam0":
            lines[3], lines[4] = lines[4], lines[3]
        (mav / cam / "data.csv").write_text("\n".join(lines) + "\n")
    _fails(capsys, [tmp_path], mav / "cam0" / "data.csv", "non-monotonic", "line 5")
