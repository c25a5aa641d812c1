"""The learned MDS on the real KITTI clip with a stalled camera, and the shipped
method's trajectory on it as a regression reference.

A file of its own: at ~130 s it is the longest reliability test, and the test files are
spread over the CI's two workers one file at a time (Makefile).
"""

from __future__ import annotations

import os
import pathlib
import shutil

import numpy as np
import pytest

from jaxloc.data import read_tum

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.mark.slow
def test_a_stalled_camera_keeps_the_kitti_ate(shared_data, tmp_path):
    """The learned MDS on the KITTI clip with frames 20-29 repeating frame 19 (the camera
    stalled for 1 s at ~12 m/s): ATE within 1.5× the run on the real frames (measured:
    0.866 m against 0.673 m; without stall detection 3.45 m, 5×). The bound is the
    spread's, not one run's: over 5 perturbed runs (`jaxloc eval --repeats 5`) the
    stalled clip scores 0.64-0.88 m against the real clip's 0.67-0.71 m, and 0.56-0.79
    against 0.69-0.79 m with every window edge updated at every keyframe
    (docs/results.md, "Where the learned VO's frame time goes"). A stall from frame 1 on
    is not covered: the motion model has seen no motion yet, so it cannot carry the pose."""
    from jaxloc.slam import load_method_config
    from jaxloc.slam import open_for_method, run_method

    clip = shared_data / "kitti_clip"
    stalled = tmp_path / "stalled"
    for cam in ("image_0", "image_1"):
        (stalled / cam).mkdir(parents=True)
        for p in sorted((clip / cam).glob("*.png")):
            k = int(p.stem)
            os.symlink(clip / cam / ("000019.png" if 20 <= k <= 29 else p.name), stalled / cam / p.name)
    for f in ("calib.txt", "times.txt", "poses.txt"):
        shutil.copy(clip / f, stalled / f)
    cfg = load_method_config(ROOT / "configs" / "mds.yaml")
    m = {}
    for name, path in (("real", clip), ("stalled", stalled)):
        m[name] = run_method(open_for_method(path, cfg), cfg, tmp_path / name)
    print({k: (v["ate_m"], v["stalled_frames"]) for k, v in m.items()})
    assert m["real"]["stalled_frames"] == 0 and m["stalled"]["stalled_frames"] == 10
    assert m["stalled"]["ate_m"] <= 1.5 * m["real"]["ate_m"]
    # The real run is the shipped method on real images; refactors must not move it.
    # tests/fixtures/kitti_clip_mds.tum is `jaxloc run ../shared/data/kitti_clip --config
    # configs/mds.yaml`; bitwise equal on the machine that wrote it, 1e-4 m allows another
    # CPU's vector code (a batch-shape change once moved 379 frames by < 1e-4 m).
    ref = read_tum(ROOT / "tests" / "fixtures" / "kitti_clip_mds.tum")
    got = read_tum(tmp_path / "real" / "trajectory.tum")
    np.testing.assert_allclose(got.timestamps, ref.timestamps, atol=1e-9)
    np.testing.assert_allclose(got.positions, ref.positions, atol=1e-4)


# --------------------------------------------------------------------------- failing runs
