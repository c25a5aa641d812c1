"""The learned MDS on the real KITTI clip with a stalled camera, and the shipped
method's trajectory on it as a regression reference.

A file of its own: at ~80 s it is the longest reliability test, and the test files are
spread over the CI's workers one file at a time (Makefile).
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
    stalled for 1 s at ~12 m/s): ATE within 1.75× the shipped method's on the real frames
    (measured with the shipped config at 192×640: 0.099 m against 0.083 m, 1.20×; at
    96×320 without the reweighting 0.643 m against 0.396 m, and without stall detection
    3.51 m, 8.9×). The bound is the spread's, not one run's: at 96×320, over 5 perturbed
    runs (`jaxloc eval --repeats 5`), the stalled clip scored 0.35-0.64 m against the real
    clip's 0.38-0.47 m (worst over best: 1.68×), and 3.34-3.55 m with
    `frontend.stall_max_diff: 0` (docs/results.md, "Real images"). A stall from frame 1 on
    is not covered: the motion model has seen no motion yet, so it cannot carry the pose.

    The real frames' run is the committed trajectory (below), not a second run: the VO is
    causal, so the stalled run's frames 0-19 are that run's frames, and checking them
    against it keeps the shipped method's regression check at half the test's time."""
    from jaxloc.outputs import trajectory_metrics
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
    seq = open_for_method(stalled, cfg)
    m = run_method(seq, cfg, tmp_path / "stalled_run")
    # tests/fixtures/kitti_clip_mds.tum is `jaxloc run ../shared/data/kitti_clip --config
    # configs/mds.yaml`: the shipped method on the real frames, ATE 0.0825 m.
    ref = read_tum(ROOT / "tests" / "fixtures" / "kitti_clip_mds.tum")
    ate_real = trajectory_metrics(seq, ref)["ate_m"]  # as the run's own metrics.json reports it
    print({"real": ate_real, "stalled": (m["ate_m"], m["stalled_frames"])})
    assert m["stalled_frames"] == 10
    assert m["ate_m"] <= 1.75 * ate_real
    # The frames before the stall are the shipped method on real images; refactors must
    # not move them. Bitwise equal on the machine that wrote the fixture. Another CPU's
    # vector code moves it: on a second 2-core machine of the same kind (Xeon at 2.0 GHz)
    # the same code gave frames 16-50 up to 2.0e-4 m off (ATE equal to 6 digits), so the
    # bound is 1e-3 m; other weights or sizes move it by decimetres (ATE 0.685 m with
    # small.eqx at 96×320, 0.396 m with the shipped weights there, 0.083 m at the shipped
    # 192×640).
    got = read_tum(tmp_path / "stalled_run" / "trajectory.tum")
    np.testing.assert_allclose(got.timestamps, ref.timestamps, atol=1e-9)
    np.testing.assert_allclose(got.positions[:20], ref.positions[:20], atol=1e-3)


# --------------------------------------------------------------------------- failing runs
