"""The dense BA factor graph of one keyframe window, as a pure description.

A :class:`BAProblem` holds everything the residuals need: the chart centre (poses and
inverse depths at the start of the solve), the camera, the edges with their targets and
confidences, and the masks that say which poses may move. It is built by
:func:`make_problem` from the public layout (poses as ``T_world_cam``) and stores poses
as ``T_cam_world`` internally, as DROID-SLAM does, so that the left-multiplied update
``exp(ξ)·T_cam_world`` perturbs the camera in its own frame.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxloc.ba._prior import RoutePrior
from jaxloc.geometry import Pinhole

__all__ = ["BAProblem", "make_problem", "DEFAULT_MIN_INVDEPTH"]

# DROID-SLAM clamps inverse depth from below after each update (disps.clamp(min=0.001)):
# a point never moves behind the camera and "at infinity" stays representable.
DEFAULT_MIN_INVDEPTH = 1e-3


class BAProblem(eqx.Module):
    """One window's dense BA factor graph (DROID-SLAM's), centred at its initial values.

    **Fields** (K keyframes, E edges, feature maps H × W):

    - `T_cam_world`: jaxlie SE3 batched (K,), world → camera, the chart centre.
    - `invdepth`: (K, H, W) inverse depth (1/m) of each keyframe's pixels, chart centre,
      already clamped to `min_invdepth`.
    - `cam`: pinhole intrinsics at feature resolution (pixels).
    - `baseline`: stereo baseline (m); the right camera sits at +baseline along x.
    - `ii`, `jj`: (E,) source and target keyframe of each edge.
    - `is_stereo`: (E,) edge maps keyframe ii's left pixels into its own right camera
      (then ``jj == ii`` and only the depth enters).
    - `target`: (E, H, W, 2) where pixel (u, v) of ii should land in frame jj (pixels).
    - `weight`: (E, H, W, 2) confidence of each target coordinate (≥ 0; 0 = unused).
    - `eta`: (K, H, W) depth damping (≥ 0, 1/(1/m)²·px²): a proximal term
      ``½ η (ρ − ρ₀)²`` anchored at the chart centre.
    - `free`: (K,) True where the pose may move (not gauge-fixed, not an empty slot).
    - `min_invdepth`: lower clamp on inverse depth (1/m).
    - `prior`: a :class:`jaxloc.ba.RoutePrior` (ground-plane cross-track and heading
      residuals per keyframe) or None (static: a problem with a prior is another program).
    """

    T_cam_world: jaxlie.SE3
    invdepth: Float[Array, "K H W"]
    cam: Pinhole
    baseline: Float[Array, ""]
    ii: Int[Array, " E"]
    jj: Int[Array, " E"]
    is_stereo: Bool[Array, " E"]
    target: Float[Array, "E H W 2"]
    weight: Float[Array, "E H W 2"]
    eta: Float[Array, "K H W"]
    free: Bool[Array, " K"]
    min_invdepth: Float[Array, ""]
    prior: RoutePrior | None = None

    @property
    def num_keyframes(self) -> int:
        return self.invdepth.shape[0]

    @property
    def num_edges(self) -> int:
        return self.ii.shape[0]

    @property
    def shape(self) -> tuple[int, int]:
        """Feature-map size (H, W)."""
        return self.invdepth.shape[1], self.invdepth.shape[2]

    def recentred(self, T_cam_world: jaxlie.SE3, invdepth: Float[Array, "K H W"]) -> "BAProblem":
        """The same factor graph with the chart (and the η anchor) moved to new values."""
        return eqx.tree_at(
            lambda p: (p.T_cam_world, p.invdepth),
            self,
            (T_cam_world, jnp.maximum(invdepth, self.min_invdepth)),
        )


def make_problem(
    poses: jaxlie.SE3,
    invdepth: Float[ArrayLike, "K H W"],
    cam: Pinhole,
    baseline: Float[ArrayLike, ""],
    ii: Int[ArrayLike, " E"],
    jj: Int[ArrayLike, " E"],
    is_stereo: Bool[ArrayLike, " E"],
    target: Float[ArrayLike, "E H W 2"],
    weight: Float[ArrayLike, "E H W 2"],
    eta: Float[ArrayLike, "K H W"] | None = None,
    *,
    n_fixed: int = 1,
    pose_mask: Bool[ArrayLike, " K"] | None = None,
    free: Bool[ArrayLike, " K"] | None = None,
    min_invdepth: float = DEFAULT_MIN_INVDEPTH,
    prior: RoutePrior | None = None,
) -> BAProblem:
    """Build a :class:`BAProblem` from the public layout.

    **Arguments:**

    - `poses`: jaxlie SE3 batched (K,), **T_world_cam** (camera → world; world = first
      left camera).
    - `invdepth`: (K, H, W) inverse depth (1/m) at feature resolution.
    - `cam`: intrinsics at feature resolution; `baseline`: metres.
    - `ii`, `jj`, `is_stereo`, `target`, `weight`: the edges, see :class:`BAProblem`.
      E is static; padded edges carry zero weight.
    - `eta`: (K, H, W) depth damping from the network; None = 0.

    Pixels with a non-finite target or weight get weight 0; negative weights and η
    are clipped to 0.
    - `n_fixed`: the first `n_fixed` poses are held (gauge), static.
    - `pose_mask`: (K,) False = empty ring-buffer slot: held, and its block regularised.
    - `free`: (K,) optional extra mask, False = held (e.g. tracking one frame against
      fixed keyframes).
    - `min_invdepth`: lower clamp on inverse depth (1/m).
    - `prior`: an optional :class:`jaxloc.ba.RoutePrior` on the K poses.
    """
    invdepth = jnp.asarray(invdepth)
    dtype = invdepth.dtype
    if invdepth.ndim != 3:
        raise ValueError(f"invdepth must be (K, H, W), got shape {invdepth.shape}")
    K, H, W = invdepth.shape
    if poses.wxyz_xyz.shape != (K, 7):
        raise ValueError(f"poses must be an SE3 batched ({K},), got parameters {poses.wxyz_xyz.shape}")
    ii = jnp.asarray(ii, jnp.int32)
    jj = jnp.asarray(jj, jnp.int32)
    E = ii.shape[0]
    target = jnp.asarray(target, dtype)
    weight = jnp.asarray(weight, dtype)
    for name, arr, want in (
        ("jj", jj, (E,)),
        ("is_stereo", jnp.asarray(is_stereo), (E,)),
        ("target", target, (E, H, W, 2)),
        ("weight", weight, (E, H, W, 2)),
    ):
        if arr.shape != want:
            raise ValueError(f"{name} must have shape {want}, got {arr.shape}")
    eta = jnp.zeros((K, H, W), dtype) if eta is None else jnp.broadcast_to(jnp.asarray(eta, dtype), (K, H, W))
    # A non-finite target or weight (a network glitch) drops that pixel instead of
    # poisoning the whole window: the VO must keep going.
    ok = jnp.isfinite(target) & jnp.isfinite(weight)
    ok = ok[..., :1] & ok[..., 1:]
    weight = jnp.where(ok, jnp.maximum(weight, 0.0), 0.0)
    target = jnp.where(ok, target, 0.0)
    eta = jnp.where(jnp.isfinite(eta), jnp.maximum(eta, 0.0), 0.0)
    keep = jnp.arange(K) >= n_fixed
    if pose_mask is not None:
        keep = keep & jnp.asarray(pose_mask, bool)
    if free is not None:
        keep = keep & jnp.asarray(free, bool)
    min_invdepth_arr = jnp.asarray(min_invdepth, dtype)
    return BAProblem(
        T_cam_world=poses.inverse(),
        invdepth=jnp.maximum(invdepth, min_invdepth_arr),
        cam=cam,
        baseline=jnp.asarray(baseline, dtype),
        ii=ii,
        jj=jj,
        is_stereo=jnp.asarray(is_stereo, bool),
        target=target,
        weight=weight,
        eta=eta,
        free=keep,
        min_invdepth=min_invdepth_arr,
        prior=None if prior is None else jax.tree.map(lambda a: jnp.asarray(a, dtype), prior),
    )
