"""Dense reprojection residuals and their analytic per-pixel Jacobians.

Edge e = (i, j) maps pixel ``(u, v)`` of keyframe i with inverse depth ``ρ`` into
frame j (DROID-SLAM eq. 4 with inverse depth):

    X_i = (x, y, 1, ρ),   x = (u − cx)/fx, y = (v − cy)/fy
    X_j = T_j_i X_i = (R x̄ + t ρ, ρ),      T_j_i = T_j_w T_i_w⁻¹
    r   = √w · (π(X_j) − target)

Stereo edges use the rig's fixed ``T_right_left`` instead of ``T_j_i``, so they touch
the depth only. The increment lives in a chart at the problem's centre:
``T_cam_world = exp(ξ) · T0_cam_world`` (ξ = (v, ω), jaxlie's tangent order, frozen
where ``free`` is False) and ``ρ = ρ0 + δρ``.

Each residual depends on two poses and one inverse depth; that is the structure the
Schur solver exploits, so the Jacobian is returned per edge and pixel, never assembled.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, Bool, Float

from jaxloc.ba._problem import BAProblem
from jaxloc.geometry import MIN_DEPTH, SE3, SO3, pixel_grid

__all__ = [
    "EdgeJacobians",
    "retract",
    "warp",
    "residuals",
    "cost",
    "cost_at",
    "edge_jacobians",
    "left_jacobian",
    "se3_exp",
]


class EdgeJacobians(eqx.Module):
    """Per-pixel Jacobian blocks of the (unweighted) reprojection error of every edge.

    **Fields** (N = H·W pixels):

    - `J_i`: (E, N, 2, 6) ∂(uv_j)/∂ξ_i (pixels per tangent unit; m and rad).
    - `J_j`: (E, N, 2, 6) ∂(uv_j)/∂ξ_j.
    - `J_d`: (E, N, 2) ∂(uv_j)/∂ρ_i (pixels per 1/m).
    - `error`: (E, N, 2) ``uv_j − target`` (pixels).
    - `weight`: (E, N, 2) effective weight: confidence × visibility.

    Blocks are zero where the pixel is not visible or the pose is held.
    """

    J_i: Float[Array, "E N 2 6"]
    J_j: Float[Array, "E N 2 6"]
    J_d: Float[Array, "E N 2"]
    error: Float[Array, "E N 2"]
    weight: Float[Array, "E N 2"]


def _take(T: jaxlie.SE3, idx: Array) -> jaxlie.SE3:
    return jax.tree_util.tree_map(lambda a: a[idx], T)


def retract(
    problem: BAProblem, xi: Float[Array, "K 6"], dinvdepth: Float[Array, "K H W"]
) -> tuple[jaxlie.SE3, Float[Array, "K H W"]]:
    """Poses ``T_cam_world = exp(ξ)·T0`` (ξ zeroed where held) and ``ρ = ρ0 + δρ``."""
    xi = jnp.where(problem.free[:, None], xi, 0.0)
    return se3_exp(xi) @ problem.T_cam_world, problem.invdepth + dinvdepth


def _edge_transforms(problem: BAProblem, T_cam_world: jaxlie.SE3) -> jaxlie.SE3:
    """``T_j_i`` of every edge (E,); the rig's ``T_right_left`` on stereo edges."""
    T_j_i = _take(T_cam_world, problem.jj) @ _take(T_cam_world, problem.ii).inverse()
    zero = jnp.zeros_like(problem.baseline)
    one = jnp.ones_like(problem.baseline)
    # T_right_left as (qw, qx, qy, qz, tx, ty, tz): no rotation, −baseline along x.
    T_rl = jnp.stack([one, zero, zero, zero, -problem.baseline, zero, zero]).astype(T_j_i.wxyz_xyz.dtype)
    params = jnp.where(problem.is_stereo[:, None], T_rl[None, :], T_j_i.wxyz_xyz)
    return SE3(params)


def warp(
    problem: BAProblem, T_cam_world: jaxlie.SE3, invdepth: Float[Array, "K H W"]
) -> tuple[Float[Array, "E N 4"], Float[Array, "E N 2"], Bool[Array, "E N"], jaxlie.SE3]:
    """Homogeneous points in frame j, their pixels, visibility, and ``T_j_i`` per edge.

    Returns ``(X_j (E, N, 4), uv_j (E, N, 2) px, valid (E, N), T_j_i (E,))`` with
    N = H·W; visibility is :func:`jaxloc.geometry.reproject`'s test (both depths
    above ``MIN_DEPTH``).
    """
    H, W = problem.shape
    cam = problem.cam
    dtype = invdepth.dtype
    uv = pixel_grid(H, W, dtype).reshape(-1, 2)
    xbar = jnp.stack([(uv[:, 0] - cam.cx) / cam.fx, (uv[:, 1] - cam.cy) / cam.fy, jnp.ones(H * W, dtype)], -1)
    rho = invdepth.reshape(invdepth.shape[0], -1)[problem.ii]  # (E, N)
    T_j_i = _edge_transforms(problem, T_cam_world)
    R = T_j_i.rotation().as_matrix()
    t = T_j_i.translation()
    p = jnp.einsum("eab,nb->ena", R, xbar) + t[:, None, :] * rho[..., None]
    X_j = jnp.concatenate([p, rho[..., None]], -1)
    z = p[..., 2]
    z_safe = jnp.where(jnp.abs(z) < 1e-6, jnp.where(z < 0, -1e-6, 1e-6), z)
    uv_j = jnp.stack([cam.fx * p[..., 0] / z_safe + cam.cx, cam.fy * p[..., 1] / z_safe + cam.cy], -1)
    valid = (z > MIN_DEPTH * rho) & (rho < 1.0 / MIN_DEPTH) & (rho >= 0)
    return X_j, uv_j, valid, T_j_i


def residuals(
    problem: BAProblem, xi: Float[Array, "K 6"], dinvdepth: Float[Array, "K H W"]
) -> tuple[Float[Array, "E H W 2"], Float[Array, "K H W"]]:
    """Weighted residuals at the increment ``(ξ, δρ)`` of the problem's chart.

    Returns ``(√(w·valid)·(uv_j − target)`` (E, H, W, 2) px, ``√η·δρ`` (K, H, W)); the
    BA cost is half their summed squares.
    """
    T_cw, rho = retract(problem, xi, dinvdepth)
    _, uv_j, valid, _ = warp(problem, T_cw, rho)
    E = problem.num_edges
    H, W = problem.shape
    w = problem.weight.reshape(E, -1, 2) * valid[..., None]
    r = jnp.sqrt(w) * (uv_j - problem.target.reshape(E, -1, 2))
    return r.reshape(E, H, W, 2), jnp.sqrt(problem.eta) * dinvdepth


def cost_at(problem: BAProblem, T_cam_world: jaxlie.SE3, invdepth: Float[Array, "K H W"]) -> Float[Array, ""]:
    """The BA cost ``½ Σ w‖uv_j − target‖² + ½ Σ η (ρ − ρ0)²`` (px²) at given values,
    plus half the route prior's summed squares when the problem has one.

    Poses are ``T_cam_world`` (K,). Equal to half the summed squares of
    :func:`residuals`, without square roots of the weights (differentiable at w = 0).
    """
    _, uv_j, valid, _ = warp(problem, T_cam_world, invdepth)
    E = problem.num_edges
    w = problem.weight.reshape(E, -1, 2) * valid[..., None]
    e = uv_j - problem.target.reshape(E, -1, 2)
    d = invdepth - problem.invdepth
    c = 0.5 * (jnp.sum(w * e * e) + jnp.sum(problem.eta * d * d))
    if problem.prior is not None:
        from jaxloc.ba._prior import prior_residuals

        c = c + 0.5 * jnp.sum(prior_residuals(problem.prior, T_cam_world) ** 2)
    return c


def cost(problem: BAProblem, xi: Float[Array, "K 6"], dinvdepth: Float[Array, "K H W"]) -> Float[Array, ""]:
    """:func:`cost_at` the increment ``(ξ, δρ)`` of the problem's chart."""
    return cost_at(problem, *retract(problem, xi, dinvdepth))


def _hat(w: Float[Array, "*batch 3"]) -> Float[Array, "*batch 3 3"]:
    z = jnp.zeros_like(w[..., 0])
    x, y, zz = w[..., 0], w[..., 1], w[..., 2]
    return jnp.stack([jnp.stack([z, -zz, y], -1), jnp.stack([zz, z, -x], -1), jnp.stack([-y, x, z], -1)], -2)


def _so3_coefficients(phi: Float[Array, "*batch 3"]) -> tuple[Array, Array, Array, Array]:
    # (1−cos θ)/θ², (θ−sin θ)/θ³, (θ²+2cos θ−2)/(2θ⁴), (2θ−3 sin θ+θ cos θ)/(2θ⁵),
    # with Taylor series below θ² = 1e-4 (accurate to float64 there, and smooth).
    th2 = jnp.sum(phi * phi, -1)
    small = th2 < 1e-4
    t2 = jnp.where(small, 1.0, th2)  # a safe θ² inside the unused branch (no NaN gradients)
    t = jnp.sqrt(t2)
    s, c = jnp.sin(t), jnp.cos(t)
    a = jnp.where(small, 0.5 - th2 / 24.0 + th2 * th2 / 720.0, (1.0 - c) / t2)
    b = jnp.where(small, 1.0 / 6.0 - th2 / 120.0 + th2 * th2 / 5040.0, (t - s) / (t2 * t))
    c2 = jnp.where(small, 1.0 / 24.0 - th2 / 720.0 + th2 * th2 / 40320.0, (t2 + 2.0 * c - 2.0) / (2.0 * t2 * t2))
    c3 = jnp.where(small, 1.0 / 120.0 - th2 / 2520.0 + th2 * th2 / 120960.0, (2.0 * t - 3.0 * s + t * c) / (2.0 * t2 * t2 * t))
    return a, b, c2, c3


def _so3_jl(phi: Float[Array, "*batch 3"], a: Array, b: Array) -> Float[Array, "*batch 3 3"]:
    P = _hat(phi)
    return jnp.eye(3, dtype=phi.dtype) + a[..., None, None] * P + b[..., None, None] * (P @ P)


def se3_exp(xi: Float[Array, "*batch 6"]) -> jaxlie.SE3:
    """SE3 exponential of ξ = (ρ, φ) (jaxlie's order): rotation ``exp(φ)``, translation ``J(φ) ρ``.

    The same map as ``jaxlie.SE3.exp``, but its translation near φ = 0 uses the series
    of ``J(φ) = I + ½[φ]× + …``; jaxlie's small-angle branch takes ``J ≈ R(φ)``, whose
    derivative in φ at 0 is twice the true one, so jax.linearize of the residuals
    would disagree with :func:`left_jacobian` exactly where BA starts (held rotation).
    """
    rho, phi = xi[..., :3], xi[..., 3:]
    a, b, _, _ = _so3_coefficients(phi)
    t = jnp.einsum("...ij,...j->...i", _so3_jl(phi, a, b), rho)
    return SE3.from_rotation_and_translation(SO3.exp(phi), t)


def left_jacobian(xi: Float[Array, "*batch 6"]) -> Float[Array, "*batch 6 6"]:
    """SE3 left Jacobian: ``exp(ξ + ε) ≈ exp(J_l(ξ) ε) · exp(ξ)`` (identity at ξ = 0).

    Closed form (Barfoot, *State Estimation for Robotics*, eq. 7.85–7.86) for jaxlie's
    tangent order ξ = (ρ, φ): ``[[J(φ), Q(ρ, φ)], [0, J(φ)]]``.
    """
    rho, phi = xi[..., :3], xi[..., 3:]
    a, b, c2, c3 = _so3_coefficients(phi)
    P = _hat(phi)
    R = _hat(rho)
    PP = P @ P
    PR, RP = P @ R, R @ P
    PRP = PR @ P
    J = _so3_jl(phi, a, b)
    Q = (
        0.5 * R
        + b[..., None, None] * (PR + RP + PRP)
        + c2[..., None, None] * (PP @ R + RP @ P - 3.0 * PRP)
        + c3[..., None, None] * (PRP @ P + P @ PRP)
    )
    zero = jnp.zeros_like(J)
    return jnp.concatenate([jnp.concatenate([J, Q], -1), jnp.concatenate([zero, J], -1)], -2)


def edge_jacobians(
    problem: BAProblem, xi: Float[Array, "K 6"], dinvdepth: Float[Array, "K H W"]
) -> EdgeJacobians:
    """Analytic Jacobians of every edge's reprojection at ``(ξ, δρ)``, per pixel.

    With ``X_j = (p, ρ)``, ``π`` the projection and ``η ↦ exp(η)·T_j_w`` a left
    perturbation of frame j (DROID-SLAM's ``Jj``), ``∂p/∂η = [ρ I, −[p]×]``; frame i
    enters through ``T_j_i exp(−ξ_i)``, so ``J_i = −J_j · Ad(T_j_i)``; and
    ``∂p/∂ρ = t_j_i``. The chart's left Jacobian maps the perturbation to ξ.
    """
    T_cw, rho = retract(problem, xi, dinvdepth)
    X_j, uv_j, valid, T_j_i = warp(problem, T_cw, rho)
    cam = problem.cam
    E = problem.num_edges
    p = X_j[..., :3]
    w_rho = X_j[..., 3]
    z = p[..., 2]
    z_safe = jnp.where(jnp.abs(z) < 1e-6, jnp.where(z < 0, -1e-6, 1e-6), z)
    iz = 1.0 / z_safe
    zero = jnp.zeros_like(z)
    X, Y, d = p[..., 0] * iz, p[..., 1] * iz, w_rho * iz  # normalised coordinates, ρ/Z
    # ∂π/∂p · [ρ I | −[p]×], written out per pixel (DROID-SLAM's Jj; elementwise is far
    # faster on CPU than tiny per-pixel matrix products).
    fx, fy = cam.fx, cam.fy
    Ju = jnp.stack([fx * d, zero, -fx * X * d, -fx * X * Y, fx * (1.0 + X * X), -fx * Y], -1)
    Jv = jnp.stack([zero, fy * d, -fy * Y * d, -fy * (1.0 + Y * Y), fy * X * Y, fy * X], -1)
    J_left = jnp.stack([Ju, Jv], -2)  # (E, N, 2, 6)
    t = T_j_i.translation()
    J_d = jnp.stack([fx * iz * (t[:, None, 0] - X * t[:, None, 2]), fy * iz * (t[:, None, 1] - Y * t[:, None, 2])], -1)
    # Chart (left Jacobian, zero for held poses; stereo edges touch no pose) folded into
    # one 6×6 per edge and side: J_j = J_left L_j, J_i = −J_left Ad(T_j_i) L_i.
    L = left_jacobian(xi) * problem.free[:, None, None]
    mono = (~problem.is_stereo)[:, None, None]
    M_j = L[problem.jj] * mono
    M_i = -(T_j_i.adjoint() @ L[problem.ii]) * mono
    J_i = jnp.einsum("enac,ecd->enad", J_left, M_i)
    J_j = jnp.einsum("enac,ecd->enad", J_left, M_j)
    # Invisible pixels: zero blocks (their 1/z may be huge; keep it out of the sums).
    v = valid[..., None]
    weight = problem.weight.reshape(E, -1, 2) * v
    return EdgeJacobians(
        J_i=jnp.where(v[..., None], J_i, 0.0),
        J_j=jnp.where(v[..., None], J_j, 0.0),
        J_d=jnp.where(v, J_d, 0.0),
        error=uv_j - problem.target.reshape(E, -1, 2),
        weight=weight,
    )
