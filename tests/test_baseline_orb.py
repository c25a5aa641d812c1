"""ORB-VO: stereo triangulation vs closed form, tracking a real KITTI clip, reporting
tracking failure with the length tracked."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from jaxloc.baselines import OrbVoConfig, open_for_orb, run_orb_vo, stereo_points, tracked_length_m, write_orb_outputs
from jaxloc.data import read_tum

CFG = OrbVoConfig(height=184, width=608)


@pytest.fixture(scope="module")
def kitti(request):
    from conftest import SHARED_DATA

    if not (SHARED_DATA / "kitti_clip").is_dir():
        pytest.skip("shared KITTI clip not found")
    seq = open_for_orb(SHARED_DATA / "kitti_clip", CFG, max_frames=20)
    return seq, run_orb_vo(seq, CFG)


def test_stereo_points_match_closed_form(rng):
    fx, cx, cy, b = 300.0, 160.0, 48.0, 0.5
    p = np.stack([rng.uniform(-5, 5, 40), rng.uniform(-1, 1, 40), rng.uniform(4, 40, 40)], -1)
    ul = np.stack([fx * p[:, 0] / p[:, 2] + cx, fx * p[:, 1] / p[:, 2] + cy], -1)
    ur = ul - np.stack([fx * b / p[:, 2], np.zeros(40)], -1)
    des = rng.integers(0, 256, (40, 32), dtype=np.uint8)
    kl = [cv2.KeyPoint(float(u), float(v), 7) for u, v in ul]
    kr = [cv2.KeyPoint(float(u), float(v), 7) for u, v in ur]
    perm = rng.permutation(40)
    pts, d, uv = stereo_points(kl, des, [kr[i] for i in perm], des[perm], fx, cx, cy, b, OrbVoConfig())
    assert len(pts) == 40
    np.testing.assert_allclose(pts, p, rtol=1e-4)  # z = fx b / d, x, y by back-projection
    np.testing.assert_array_equal(d, des)


def test_tracks_kitti_clip(kitti):
    seq, r = kitti
    assert not r.tracking_failed and len(r.times) == len(seq) == 20
    gt = seq.poses[:, :3, 3]
    err = np.linalg.norm(r.poses[:, :3, 3] - gt, axis=1)
    length = tracked_length_m(seq, r)
    print(f"raw error max {err.max():.3f} m over {length:.1f} m, inliers min {r.inliers.min()}")
    assert length == pytest.approx(np.linalg.norm(np.diff(gt, axis=0), axis=1).sum())
    assert err.max() < 0.03 * length  # metric stereo scale, no alignment


class _Blackout:
    """The sequence with every frame from `k` on black (the camera 'goes blind')."""

    def __init__(self, seq, k):
        self.seq, self.k = seq, k

    def __getattr__(self, name):
        return getattr(self.seq, name)

    def __len__(self):
        return len(self.seq)

    def frame(self, i):
        left, right = self.seq.frame(i)
        return (left * 0, right * 0) if i >= self.k else (left, right)


def test_tracking_failure_reports_length_tracked(kitti, tmp_path):
    seq, _ = kitti
    blind = _Blackout(seq, 12)
    r = run_orb_vo(blind, CFG)
    assert r.tracking_failed and r.failure_frame == 12 and len(r.times) == 12
    m = write_orb_outputs(blind, CFG, tmp_path, r)
    gt = seq.poses[:12, :3, 3]
    assert m["tracking_failed"] and m["tracked_frames"] == 12
    assert m["tracked_length_m"] == pytest.approx(np.linalg.norm(np.diff(gt, axis=0), axis=1).sum())
    assert len(read_tum(tmp_path / "trajectory.tum").timestamps) == 12
