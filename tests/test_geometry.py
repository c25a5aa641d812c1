import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxloc import geometry as g


def _random_pose(rng, rot=0.3, trans=1.0):
    xi = np.concatenate([rng.normal(0, trans, 3), rng.normal(0, rot, 3)])
    return g.SE3.exp(jnp.asarray(xi))


def test_identity_gives_zero_flow():
    cam = g.Pinhole(100.0, 100.0, 31.5, 23.5)
    inv = jnp.full((24, 32), 0.2)
    flow, valid = g.induced_flow(cam, g.SE3.identity(), g.SE3.identity(), inv)
    assert valid.all()
    np.testing.assert_allclose(flow, 0.0, atol=1e-5)


def test_backproject_reproject_roundtrip(rng):
    with jax.enable_x64(True):
        cam = g.Pinhole(320.0, 310.0, 160.2, 120.7)
        uv = jnp.asarray(rng.uniform(0, 300, (50, 2)))
        depth = jnp.asarray(rng.uniform(1, 50, 50))
        T = _random_pose(rng, 0.1, 0.5)
        p = g.backproject_points(cam, uv, depth)
        # Euclidean path vs homogeneous inverse-depth path
        p_j = jax.vmap(T.inverse().apply)(p)
        uv_ref = jnp.stack([cam.fx * p_j[:, 0] / p_j[:, 2] + cam.cx, cam.fy * p_j[:, 1] / p_j[:, 2] + cam.cy], -1)
        uv_j, valid = g.reproject(cam, cam, T.inverse(), uv, 1.0 / depth)
        ok = np.asarray(p_j[:, 2] > g.MIN_DEPTH)
        assert (np.asarray(valid) == ok).all()
        np.testing.assert_allclose(uv_j[ok], uv_ref[ok], rtol=1e-10, atol=1e-8)
        # back again with the target inverse depth
        X_j = g.transform_homogeneous(T.inverse(), g.backproject(cam, uv, 1.0 / depth))
        uv2, inv_j = g.project(cam, X_j)
        uv_back, _ = g.reproject(cam, cam, T, uv2, inv_j)
        np.testing.assert_allclose(uv_back[ok], uv[ok], atol=1e-8)


def test_reproject_jacobian_matches_finite_differences(rng):
    with jax.enable_x64(True):
        cam = g.Pinhole(200.0, 200.0, 64.0, 48.0)
        uv = jnp.asarray([[10.0, 20.0], [100.0, 70.0], [64.0, 48.0]])
        inv = jnp.asarray([0.1, 0.5, 0.02])
        T0 = _random_pose(rng, 0.05, 0.2)

        def f(params):
            xi, rho = params[:6], params[6:]
            uv_j, _ = g.reproject(cam, cam, g.SE3.exp(xi) @ T0, uv, rho)
            return uv_j.ravel()

        x0 = jnp.concatenate([jnp.zeros(6), inv])
        J_fwd = jax.jacfwd(f)(x0)
        J_rev = jax.jacrev(f)(x0)
        eps = 1e-6
        J_fd = jnp.stack([(f(x0 + eps * e) - f(x0 - eps * e)) / (2 * eps) for e in jnp.eye(9)], axis=1)
        np.testing.assert_allclose(J_fwd, J_rev, rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(J_fwd, J_fd, rtol=1e-6, atol=1e-6)


def test_induced_flow_batched_jit_grad():
    cam = g.Pinhole(100.0, 100.0, 15.5, 11.5)
    inv = jnp.full((24, 32), 0.1)
    Ts = g.SE3.exp(jnp.stack([jnp.array([0.1, 0, 0.5, 0, 0.02, 0]), jnp.array([0, 0.1, 0.2, 0.01, 0, 0])]))
    f = jax.jit(jax.vmap(lambda T: g.induced_flow(cam, g.SE3.identity(), T, inv)[0]))
    out = f(Ts)
    assert out.shape == (2, 24, 32, 2)
    grad = jax.grad(lambda x: g.induced_flow(cam, g.SE3.identity(), g.SE3.exp(x), inv)[0].sum())(jnp.zeros(6))
    assert jnp.all(jnp.isfinite(grad)) and jnp.any(grad != 0)


def test_stereo_rig_disparity_and_right_projection():
    rig = g.StereoRig(g.Pinhole(700.0, 700.0, 600.0, 180.0), 0.54, 370, 1226)
    depth = jnp.array([5.0, 20.0])
    uv = jnp.array([[600.0, 180.0], [300.0, 100.0]])
    uv_r, valid = g.reproject(rig.cam, rig.cam, rig.T_right_left(), uv, 1.0 / depth)
    assert valid.all()
    np.testing.assert_allclose(uv[:, 0] - uv_r[:, 0], rig.disparity(depth), rtol=1e-5)
    np.testing.assert_allclose(uv_r[:, 1], uv[:, 1], atol=1e-4)


def test_rig_rescaling_keeps_rays():
    rig = g.StereoRig(g.Pinhole(700.0, 690.0, 611.3, 181.7), 0.54, 368, 1224)
    small = rig.resized(184, 612)
    # the same ray through pixel centres: pixel (u, v) full ~ ((u+.5)/2-.5, (v+.5)/2-.5) small
    u, v = 400.0, 100.0
    ray_full = ((u - rig.cam.cx) / rig.cam.fx, (v - rig.cam.cy) / rig.cam.fy)
    us, vs = (u + 0.5) / 2 - 0.5, (v + 0.5) / 2 - 0.5
    ray_small = ((us - small.cam.cx) / small.cam.fx, (vs - small.cam.cy) / small.cam.fy)
    np.testing.assert_allclose(ray_full, ray_small, rtol=1e-6)
    assert rig.downsampled(8).height == 46
    with pytest.raises(ValueError, match="divisible by 8"):
        g.StereoRig(rig.cam, 0.5, 370, 1226).downsampled(8)


@pytest.mark.parametrize("R", [0.5, 7.0, 120.0])
def test_menger_curvature_on_circle(R, rng):
    with jax.enable_x64(True):
        th = np.sort(rng.uniform(0, 2 * np.pi, 3))
        pts = np.stack([R * np.cos(th), R * np.sin(th)], -1) + rng.normal(0, 10, 2)
        k = g.menger_curvature(*map(jnp.asarray, pts))
        np.testing.assert_allclose(k, 1.0 / R, rtol=1e-9)
        # 3-D, circle in a tilted plane
        Rm = np.linalg.qr(rng.normal(size=(3, 3)))[0]
        p3 = np.concatenate([pts, np.zeros((3, 1))], 1) @ Rm.T
        np.testing.assert_allclose(g.menger_curvature(*map(jnp.asarray, p3)), 1.0 / R, rtol=1e-9)
    line = jnp.array([[0.0, 0], [1, 1], [2, 2]])
    assert float(g.menger_curvature(*line)) == pytest.approx(0.0, abs=1e-6)
    same = jnp.zeros((3, 2))
    assert float(g.menger_curvature(*same)) == 0.0


def test_ground_heading():
    # camera yawed right by 30° about the down (y) axis: forward (z) rotates toward +x
    T = g.SE3.from_rotation_and_translation(g.SO3.from_y_radians(jnp.deg2rad(30.0)), jnp.array([1.0, 2.0, 3.0]))
    assert float(g.ground_heading(T)) == pytest.approx(np.deg2rad(30.0), rel=1e-5)
    np.testing.assert_allclose(g.ground_xy(T), [1.0, 3.0])
    assert float(g.wrap_angle(jnp.array(3 * np.pi / 2))) == pytest.approx(-np.pi / 2, rel=1e-6)


@pytest.mark.parametrize("yaw_deg", [-170.0, -30.0, 0.0, 75.0, 180.0])
def test_ground_directions_are_the_level_cameras_axes(yaw_deg):
    # a level camera's optical axis (z) and right axis (x), read off its rotation matrix
    R = np.asarray(g.SO3.from_y_radians(jnp.deg2rad(yaw_deg)).as_matrix())
    psi = g.ground_heading(g.SE3.from_rotation(g.SO3.from_y_radians(jnp.deg2rad(yaw_deg))))
    np.testing.assert_allclose(g.ground_forward(psi), R[[0, 2], 2], atol=1e-6)
    np.testing.assert_allclose(g.ground_right(psi), R[[0, 2], 0], atol=1e-6)


def test_sim3_roundtrip_and_inverse(rng):
    with jax.enable_x64(True):
        S = g.Sim3.from_scale_rotation_translation(2.5, g.SO3.exp(jnp.asarray(rng.normal(0, 1, 3))), jnp.asarray(rng.normal(0, 3, 3)))
        M = S.as_matrix()
        S2 = g.Sim3.from_matrix(M)
        np.testing.assert_allclose(S2.as_matrix(), M, atol=1e-12)
        p = jnp.asarray(rng.normal(size=(5, 3)))
        np.testing.assert_allclose(S.inverse().apply(S.apply(p)), p, atol=1e-12)
        np.testing.assert_allclose((S @ S.inverse()).as_matrix(), np.eye(4), atol=1e-12)
        np.testing.assert_allclose(S.apply(p), (M[:3, :3] @ p.T).T + M[:3, 3], atol=1e-12)


def test_se3_from_kitti_matrix_and_interpolation(rng):
    with jax.enable_x64(True):
        T = _random_pose(rng)
        M = np.asarray(T.as_matrix())[:3]
        np.testing.assert_allclose(g.se3_from_matrix(jnp.asarray(M)).as_matrix(), T.as_matrix(), atol=1e-12)
        T2 = _random_pose(rng)
        np.testing.assert_allclose(g.se3_interpolate(T, T2, 0.0).as_matrix(), T.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(g.se3_interpolate(T, T2, 1.0).as_matrix(), T2.as_matrix(), atol=1e-10)
