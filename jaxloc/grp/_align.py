"""Alignment of the route to the SLAM frame at the start point (a 2D similarity).

The route, in local ``(east, north)`` metres, is translated so that the vehicle's start
lands on the start pose, rotated about it so that the route's initial direction matches
the vehicle's initial driving direction on the ground plane, and optionally scaled
(monocular SLAM has no metric scale). All functions are pure and jittable, so the step
may also re-align online once the first metres of VO are known.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Bool, Float

from jaxloc.geometry import wrap_angle
from jaxloc.grp._route import Route

__all__ = ["GroundAlignment", "align_route", "initial_heading", "rotate_ground"]


def rotate_ground(theta: Float[ArrayLike, ""], xy: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 2"]:
    """Rotate ground vectors ``(x, z)`` so that their heading (from +z toward +x) grows by θ (rad).

    This is a rotation by θ about world −y (up), i.e. what a right turn by θ does.
    """
    theta = jnp.asarray(theta)
    xy = jnp.asarray(xy)
    c, s = jnp.cos(theta), jnp.sin(theta)
    x, z = xy[..., 0], xy[..., 1]
    return jnp.stack([c * x + s * z, -s * x + c * z], axis=-1)


class GroundAlignment(eqx.Module):
    """``p_world = anchor_world + scale · R(θ) · (p_local − anchor_local)`` on the ground plane.

    **Fields:**

    - `theta`: () rotation (rad) added to every heading.
    - `anchor_local`: (2,) pivot in the route's local frame (m).
    - `anchor_world`: (2,) where the pivot lands in the SLAM ground frame ``(x, z)``.
    - `log_scale`: () natural log of the scale (SLAM units per metre).
    """

    theta: Float[Array, ""]
    anchor_local: Float[Array, "2"]
    anchor_world: Float[Array, "2"]
    log_scale: Float[Array, ""]

    @staticmethod
    def from_start(
        anchor_local: Float[ArrayLike, "2"],
        heading_local: Float[ArrayLike, ""],
        anchor_world: Float[ArrayLike, "2"],
        heading_world: Float[ArrayLike, ""],
        scale: Float[ArrayLike, ""] = 1.0,
    ) -> "GroundAlignment":
        """The alignment mapping the local start/heading onto the world start/heading."""
        heading_world = jnp.asarray(heading_world)
        return GroundAlignment(
            theta=wrap_angle(heading_world - jnp.asarray(heading_local, heading_world.dtype)),
            anchor_local=jnp.asarray(anchor_local, heading_world.dtype),
            anchor_world=jnp.asarray(anchor_world, heading_world.dtype),
            log_scale=jnp.log(jnp.asarray(scale, heading_world.dtype)),
        )

    @property
    def scale(self) -> Array:
        return jnp.exp(self.log_scale)

    def apply(self, p_local: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 2"]:
        """Local ``(east, north)`` (m) → world ``(x, z)``."""
        d = jnp.asarray(p_local) - self.anchor_local
        return self.anchor_world + self.scale * rotate_ground(self.theta, d)

    def apply_inverse(self, p_world: Float[ArrayLike, "*batch 2"]) -> Float[Array, "*batch 2"]:
        """World ``(x, z)`` → local ``(east, north)`` (m)."""
        d = (jnp.asarray(p_world) - self.anchor_world) / self.scale
        return self.anchor_local + rotate_ground(-self.theta, d)


def align_route(route: Route, alignment: GroundAlignment) -> Route:
    """The route mapped by `alignment`: points moved, headings rotated, lengths scaled."""
    pts = alignment.apply(route.points)
    heading = route.heading + alignment.theta
    heading = heading + (wrap_angle(heading[0]) - heading[0])  # start in [-π, π), still unwrapped
    return Route(
        points=pts.astype(route.points.dtype),
        heading=heading.astype(route.heading.dtype),
        s=(route.s * alignment.scale).astype(route.s.dtype),
        curvature=(route.curvature / alignment.scale).astype(route.curvature.dtype),
        heading_sigma=route.heading_sigma,  # a ratio of lengths: unchanged by the similarity
        count=route.count,
    )


def initial_heading(
    xy: Float[ArrayLike, "K 2"], distance: Float[ArrayLike, ""], valid: Bool[ArrayLike, " K"] | None = None
) -> tuple[Float[Array, ""], Bool[Array, ""]]:
    """Initial direction (rad, from +z toward +x) of a path of ground points (K, 2).

    The chord from the first point to the first one at least `distance` (m) away from
    it (the last valid one if none is): robust to wiggles that a first-segment heading
    would follow. Works for a route's vertices and for the first VO positions (the
    "vehicle's initial driving direction"). Returns the heading and whether the path
    moved at all (False: heading 0).
    """
    xy = jnp.asarray(xy)
    k = xy.shape[0]
    valid = jnp.ones(k, bool) if valid is None else jnp.asarray(valid)
    r = jnp.linalg.norm(xy - xy[0], axis=-1)
    far = valid & (r >= distance)
    last_valid = jnp.max(jnp.where(valid, jnp.arange(k), 0))
    idx = jnp.where(jnp.any(far), jnp.argmax(far), last_valid)
    d = xy[idx] - xy[0]
    moved = jnp.linalg.norm(d) > 1e-6
    return jnp.where(moved, jnp.arctan2(d[0], d[1]), 0.0), moved
