"""The trajectory figure: framed on the drive (not the whole route), equal axes, an error
panel equal to an independent per-frame distance, GRP / route-prior frames marked."""

from __future__ import annotations

import numpy as np
import pytest

from jaxloc.viz import Track, save_figure, trajectory_figure


def _drive(n=74):
    z = np.linspace(0.0, 73.0, n)  # 73 m almost straight, like the demo
    gt = np.stack([0.02 * z, np.zeros(n), z], 1)
    est = gt + np.stack([0.05 * z, np.zeros(n), -0.01 * z], 1)  # drifting estimate
    route = np.stack([np.zeros(201), np.linspace(-5.0, 195.0, 201)], 1)  # runs on to 200 m
    return gt, est, route


def test_frames_the_drive_and_plots_the_error(tmp_path):
    gt, est, route = _drive()
    used = np.zeros(len(gt), bool)
    used[[10, 30, 31, 50]] = True
    replaced = np.zeros(len(gt), bool)
    replaced[31] = True
    fig = trajectory_figure([Track("MDS+GRP", est, used, replaced)], gt, route, "demo")
    top, bottom = fig.axes[:2]
    (x0, x1), (z0, z1) = top.get_xlim(), top.get_ylim()
    pts = np.concatenate([gt[:, [0, 2]], est[:, [0, 2]]])
    assert (pts[:, 0] > x0).all() and (pts[:, 0] < x1).all() and (pts[:, 1] > z0).all() and (pts[:, 1] < z1).all()
    assert z1 - z0 < 1.3 * 73.0  # the drive, not the 200 m route
    assert z1 < 90.0
    assert top.get_aspect() == 1.0  # equal axes: metres are metres
    assert x1 - x0 >= 0.35 * (z1 - z0)  # a straight drive is not a sliver
    # error panel: |est - gt| per frame against the distance along the GT
    line = next(ln for ln in bottom.get_lines() if ln.get_label() == "MDS+GRP")
    s_ref = np.r_[0.0, np.cumsum(np.hypot(np.diff(gt[:, 0]), np.diff(gt[:, 2])))]
    err_ref = np.sqrt((0.05 * gt[:, 2]) ** 2 + (0.01 * gt[:, 2]) ** 2)
    np.testing.assert_allclose(line.get_xdata(), s_ref, rtol=1e-12)
    np.testing.assert_allclose(line.get_ydata(), err_ref, rtol=1e-9, atol=1e-12)
    # marks: one GRP triangle per used_grp frame, one cross per replaced frame, in both panels
    for ax in (top, bottom):
        marks = {c.get_label(): c.get_offsets() for c in ax.collections}
        assert len(marks["MDS+GRP: GRP prediction"]) == 4
        assert len(marks["MDS+GRP: route prior replaced"]) == 1
    np.testing.assert_allclose(bottom.collections[1].get_offsets()[0], [s_ref[31], err_ref[31]])
    save_figure(fig, tmp_path / "t.png")
    assert (tmp_path / "t.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_without_ground_truth_one_panel():
    _, est, route = _drive()
    fig = trajectory_figure([Track("MDS", est)], None, route)
    assert len(fig.axes) == 1
    assert fig.axes[0].get_ylim()[1] < 90.0
    assert not fig.axes[0].collections  # nothing to mark
    import matplotlib.pyplot as plt

    plt.close(fig)
    with pytest.raises(ValueError):
        trajectory_figure([], None, None)  # nothing to frame
