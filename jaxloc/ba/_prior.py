"""A pose prior on the ground plane: keyframes held softly to a road polyline.

A route (an OSM/OSRM polyline) knows the road, not where on it the car is: it constrains
the cross-track position and the heading well and the along-track position not at all.
:class:`RoutePrior` therefore has two residuals per keyframe, both on the ground plane
(world x–z, headings from +z toward +x, as :mod:`jaxloc.geometry`):

- cross-track: ``w_lat · n·(c − p)``, the signed distance of the camera centre ``c``
  from the route's tangent line through ``p`` (unit normal ``n``);
- heading: ``w_head · wrap(ψ(T) − ψ_route)``, the camera's forward-axis heading against
  the route tangent's, wrapped to (−π, π].

Along the track there is no residual. A third, optional residual is a soft gauge: a
keyframe held to an anchor pose by ``w_anchor ⊙ log(T_anchor⁻¹ T)`` (6 weights, in the
anchor camera's frame: x right, y down, z forward, then rotations about them). With the
oldest keyframe of a window anchored tightly along the track, in height, pitch and roll
but loosely across the track and in yaw, the route can turn and shift the whole window
onto the road, which a held oldest keyframe forbids: a VO's accumulated heading error
is in the held keyframe too, and the relative constraints then fight any correction.

The weights are square roots of information
(1/σ); the caller folds a robust loss in as IRLS weights computed at the chart centre
(a Cauchy or Huber weight of the residual there), so a wrong route match gets a small
weight instead of dragging the window. The residuals touch one pose each, so they only
add 6×6 blocks to the pose block of the Schur-reduced system
(:func:`add_prior_blocks`).
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, ArrayLike, Float

__all__ = ["RoutePrior", "make_route_prior", "prior_residuals", "add_prior_blocks", "robust_weight"]


class RoutePrior(eqx.Module):
    """Per-keyframe ground-plane constraints (K keyframes; a zero weight = none).

    **Fields:** `point` (K, 2) a route point (world x, z) on the tangent line the
    keyframe is held to; `normal` (K, 2) the line's unit normal; `heading` (K,) the
    route tangent's heading (rad); `w_lateral` (K,) 1/m and `w_heading` (K,) 1/rad, the
    residuals' weights; `anchor` (K, 7) an anchor pose (world ← camera, wxyz_xyz) and
    `w_anchor` (K, 6) the soft gauge's weights (1/m for x, y, z, then 1/rad; zero = none).
    """

    point: Float[Array, "K 2"]
    normal: Float[Array, "K 2"]
    heading: Float[Array, " K"]
    w_lateral: Float[Array, " K"]
    w_heading: Float[Array, " K"]
    anchor: Float[Array, "K 7"]
    w_anchor: Float[Array, "K 6"]


def make_route_prior(
    point: Float[ArrayLike, "K 2"],
    tangent: Float[ArrayLike, "K 2"],
    w_lateral: Float[ArrayLike, " K"],
    w_heading: Float[ArrayLike, " K"],
    anchor: jaxlie.SE3 | None = None,
    w_anchor: Float[ArrayLike, "K 6"] | None = None,
) -> RoutePrior:
    """A :class:`RoutePrior` from route points and tangents (ground plane, (x, z);
    tangents need not be unit) and optionally anchor poses (world ← camera, batch K)
    with their weights. Non-finite inputs give a zero weight."""
    point = jnp.asarray(point)
    t = jnp.asarray(tangent, point.dtype)
    norm = jnp.linalg.norm(t, axis=-1)
    ok = jnp.isfinite(norm) & (norm > 0) & jnp.isfinite(point).all(-1)
    t = jnp.where(ok[:, None], t / jnp.where(ok, norm, 1.0)[:, None], jnp.array([0.0, 1.0], point.dtype))
    normal = jnp.stack([t[:, 1], -t[:, 0]], -1)  # the tangent turned by −90° on the ground
    clean = lambda w: jnp.where(ok & jnp.isfinite(jnp.asarray(w, point.dtype)), jnp.maximum(jnp.asarray(w, point.dtype), 0.0), 0.0)  # noqa: E731
    K = point.shape[0]
    if anchor is None:
        q = jnp.broadcast_to(jaxlie.SE3.identity().wxyz_xyz.astype(point.dtype), (K, 7))
        wa = jnp.zeros((K, 6), point.dtype)
    else:
        q = jnp.asarray(anchor.wxyz_xyz, point.dtype)
        wa = jnp.broadcast_to(jnp.asarray(w_anchor if w_anchor is not None else 0.0, point.dtype), (K, 6))
        good = jnp.all(jnp.isfinite(q), axis=-1)
        q = jnp.where(good[:, None], q, jaxlie.SE3.identity().wxyz_xyz.astype(point.dtype))
        wa = jnp.where(good[:, None] & jnp.isfinite(wa), jnp.maximum(wa, 0.0), 0.0)
    return RoutePrior(
        point=jnp.where(ok[:, None], point, 0.0),
        normal=normal,
        heading=jnp.arctan2(t[:, 0], t[:, 1]),
        w_lateral=clean(w_lateral),
        w_heading=clean(w_heading),
        anchor=q,
        w_anchor=wa,
    )


def _pose_terms(T_cam_world: jaxlie.SE3) -> tuple[Array, Array]:
    T_wc = T_cam_world.inverse()
    c = T_wc.translation()[..., jnp.array([0, 2])]
    fwd = T_wc.rotation() @ jnp.array([0.0, 0.0, 1.0], c.dtype)
    return c, jnp.arctan2(fwd[..., 0], fwd[..., 2])


def _wrap(a: Array) -> Array:
    return jnp.arctan2(jnp.sin(a), jnp.cos(a))


def prior_residuals(prior: RoutePrior, T_cam_world: jaxlie.SE3) -> Float[Array, "K 8"]:
    """(K, 8) weighted residuals at poses ``T_cam_world`` (K,): cross-track, heading, and
    the six of the soft gauge (zero where its weights are)."""
    c, psi = _pose_terms(T_cam_world)
    lateral = jnp.sum(prior.normal * (c - prior.point), axis=-1)
    E = jaxlie.SE3(prior.anchor).inverse() @ T_cam_world.inverse()
    return jnp.concatenate(
        [jnp.stack([prior.w_lateral * lateral, prior.w_heading * _wrap(psi - prior.heading)], -1), prior.w_anchor * E.log()], -1
    )


def add_prior_blocks(H_pp: Float[Array, "P P"], g_p: Float[Array, " P"], prior: RoutePrior, T_cam_world: jaxlie.SE3, xi: Float[Array, "K 6"], free) -> tuple[Array, Array]:
    """``H_pp += JᵀJ`` and ``g_p += Jᵀr`` of the prior at the increment ξ (``exp(ξ)·T``),
    one 6×6 block per free keyframe (held ones get nothing)."""
    from jaxloc.ba._residuals import se3_exp

    K = xi.shape[0]

    def one(p, T, x):  # (residual, residual): jacfwd's aux hands back the value it computed
        r = prior_residuals(jax.tree.map(lambda a: a[None], p), se3_exp(x[None]) @ jaxlie.SE3(T.wxyz_xyz[None]))[0]
        return r, r

    J, r = jax.vmap(jax.jacfwd(one, argnums=2, has_aux=True))(prior, T_cam_world, xi)  # (K, 8, 6), (K, 8)
    J = jnp.where(jnp.asarray(free)[:, None, None], J, 0.0)
    blocks = jnp.einsum("kra,krb->kab", J, J)
    H = H_pp.reshape(K, 6, K, 6)
    H = H.at[jnp.arange(K), :, jnp.arange(K), :].add(blocks)
    return H.reshape(6 * K, 6 * K), g_p + jnp.einsum("kra,kr->ka", J, r).reshape(-1)


def robust_weight(r: Float[ArrayLike, "*n"], scale: Float[ArrayLike, ""], kind: str = "cauchy") -> Array:
    """IRLS weight of a residual `r` (in units of σ) for a robust loss: ``1/(1+(r/s)²)``
    (Cauchy) or ``min(1, s/|r|)`` (Huber); `scale` s > 0."""
    r = jnp.abs(jnp.asarray(r))
    if kind == "cauchy":
        return 1.0 / (1.0 + (r / scale) ** 2)
    if kind == "huber":
        return jnp.minimum(1.0, scale / jnp.maximum(r, 1e-12))
    raise ValueError(f"robust loss must be cauchy or huber, got {kind!r}")
