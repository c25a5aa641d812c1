"""Gauss–Newton normal equations with DROID-SLAM's block structure, and their Schur solve.

Variables: P = 6K pose coordinates and K·N inverse depths (N = H·W pixels). Every
residual touches two poses and one depth, so

    [ H_pp  B    ] [δp]     [g_p]
    [ Bᵀ    diag ] [δd] = − [g_d]

with a dense (P, P) pose block, a diagonal depth block, and a coupling ``B`` that is
stored as (P, K, N): row a (pose coordinate), depth keyframe k, pixel n. Eliminating
the depths (Schur complement) leaves a small dense (P, P) system solved by Cholesky;
the depths follow by back-substitution. Nothing of size (residuals × unknowns) is formed.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jax.scipy.linalg as jsl
from jaxtyping import Array, ArrayLike, Bool, Float, Int

from jaxloc.ba._residuals import EdgeJacobians

__all__ = ["NormalEquations", "PoseNormalEquations", "normal_equations", "schur_solve", "pose_solve"]


class NormalEquations(eqx.Module):
    """``JᵀWJ`` and ``JᵀWr`` in block form (P = 6K pose coordinates, N = H·W).

    **Fields:**

    - `H_pp`: (P, P) pose block; `g_p`: (P,) pose gradient.
    - `B`: (P, K, N) pose–depth coupling (depth of keyframe k, pixel n).
    - `H_dd`: (K, N) diagonal depth block; `g_d`: (K, N) depth gradient.
    - `held`: (P,) True on coordinates of held poses (zero rows, see `schur_solve`).
    """

    H_pp: Float[Array, "P P"]
    g_p: Float[Array, " P"]
    B: Float[Array, "P K N"]
    H_dd: Float[Array, "K N"]
    g_d: Float[Array, "K N"]
    held: Bool[Array, " P"]

    def scaled(self, s_p: Float[Array, " P"], s_d: Float[Array, "K N"]) -> "NormalEquations":
        """The system in scaled variables ``y = s ⊙ x``: ``H ↦ S⁻¹ H S⁻¹``, ``g ↦ S⁻¹ g``."""
        return NormalEquations(
            H_pp=self.H_pp / (s_p[:, None] * s_p[None, :]),
            g_p=self.g_p / s_p,
            B=self.B / (s_p[:, None, None] * s_d[None]),
            H_dd=self.H_dd / (s_d * s_d),
            g_d=self.g_d / s_d,
            held=self.held,
        )

    def pose_part(self) -> "PoseNormalEquations":
        """The pose block alone (for motion-only solves)."""
        return PoseNormalEquations(self.H_pp, self.g_p, self.held)


def normal_equations(
    jac: EdgeJacobians,
    ii: Int[Array, " E"],
    jj: Int[Array, " E"],
    free: Bool[Array, " K"],
    eta: Float[Array, "K N"],
    dinvdepth: Float[Array, "K N"],
) -> NormalEquations:
    """Accumulate the per-pixel blocks into the structured normal equations.

    Adds the depth damping ``½ η δρ²`` (diagonal ``η``, gradient ``η δρ``). Edge
    contributions are scattered onto their keyframes, so E can be any static size.
    """
    K = free.shape[0]
    N = jac.J_d.shape[1]
    E = jac.J_d.shape[0]
    J = jnp.concatenate([jac.J_i, jac.J_j], -1)  # (E, N, 2, 12)
    wJ = jac.weight[..., None] * J
    # Contractions over pixels as batched (12 × 2N)·(2N × 12) matmuls: much faster on
    # CPU than the equivalent einsum's layout.
    wJt = wJ.reshape(E, -1, 12).transpose(0, 2, 1)
    H_e = jnp.matmul(wJt, J.reshape(E, -1, 12))  # (E, 12, 12)
    g_e = jnp.matmul(wJt, jac.error.reshape(E, -1, 1))[..., 0]  # (E, 12)
    B_e = jnp.sum(wJ * jac.J_d[..., None], axis=2)  # (E, N, 12)
    dtype = J.dtype

    H = jnp.zeros((K, K, 6, 6), dtype)
    H = H.at[ii, ii].add(H_e[:, :6, :6]).at[ii, jj].add(H_e[:, :6, 6:])
    H = H.at[jj, ii].add(H_e[:, 6:, :6]).at[jj, jj].add(H_e[:, 6:, 6:])
    g = jnp.zeros((K, 6), dtype).at[ii].add(g_e[:, :6]).at[jj].add(g_e[:, 6:])
    Bm = jnp.zeros((K, K, N, 6), dtype)  # (pose, depth keyframe, pixel, coordinate)
    Bm = Bm.at[ii, ii].add(B_e[..., :6]).at[jj, ii].add(B_e[..., 6:])
    wd = jac.weight * jac.J_d
    H_dd = jnp.zeros((K, N), dtype).at[ii].add(jnp.sum(wd * jac.J_d, -1)) + eta
    g_d = jnp.zeros((K, N), dtype).at[ii].add(jnp.sum(wd * jac.error, -1)) + eta * dinvdepth

    P = 6 * K
    return NormalEquations(
        H_pp=H.transpose(0, 2, 1, 3).reshape(P, P),
        g_p=g.reshape(P),
        B=Bm.transpose(0, 3, 1, 2).reshape(P, K, N),
        H_dd=H_dd,
        g_d=g_d,
        held=jnp.repeat(~free, 6),
    )


class PoseNormalEquations(eqx.Module):
    """The pose part of :class:`NormalEquations` (depths held): `H_pp`, `g_p`, `held`."""

    H_pp: Float[Array, "P P"]
    g_p: Float[Array, " P"]
    held: Bool[Array, " P"]


def _regularised_pose_block(
    neq: NormalEquations | PoseNormalEquations, damping_p: Float[Array, " P"]
) -> Float[Array, "P P"]:
    # Held poses have zero rows and columns; an identity there keeps the system
    # non-singular and, as their gradient is zero, leaves their step at exactly zero.
    diag = damping_p + neq.held.astype(neq.H_pp.dtype)
    return neq.H_pp + jnp.diag(diag)


def schur_solve(
    neq: NormalEquations,
    damping_p: Float[ArrayLike, "..."],
    damping_d: Float[ArrayLike, "..."],
) -> tuple[Float[Array, " P"], Float[Array, "K N"]]:
    """Solve ``(H + diag(λ_p, λ_d)) δ = −g`` by eliminating the depths.

    ``damping_p`` broadcasts to (P,), ``damping_d`` to (K, N) (scalars allowed).

    ``S = H_pp + λ_p − B C⁻¹ Bᵀ`` with ``C = H_dd + λ_d`` (diagonal), ``δp = S⁻¹ (−g_p +
    B C⁻¹ g_d)`` by Cholesky, ``δd = −C⁻¹ (g_d + Bᵀ δp)``. A singular or indefinite S
    gives non-finite steps, which the caller treats as a failed (rejected) step.
    """
    P = neq.g_p.shape[0]
    damping_p = jnp.broadcast_to(jnp.asarray(damping_p, neq.H_pp.dtype), (P,))
    C = neq.H_dd + damping_d
    Q = 1.0 / C
    BQ = neq.B * Q[None]
    K, N = Q.shape
    S = _regularised_pose_block(neq, damping_p) - BQ.reshape(P, -1) @ neq.B.reshape(P, -1).T
    rhs = -neq.g_p + BQ.reshape(P, -1) @ neq.g_d.reshape(-1)
    dp = jsl.cho_solve(jsl.cho_factor(S, lower=True), rhs)
    dd = -Q * (neq.g_d + jnp.einsum("akn,a->kn", neq.B, dp))
    return dp, dd


def pose_solve(
    neq: NormalEquations | PoseNormalEquations, damping_p: Float[ArrayLike, "..."]
) -> Float[Array, " P"]:
    """Solve the pose-only system ``(H_pp + λ_p) δp = −g_p`` (depths held), by Cholesky."""
    P = neq.g_p.shape[0]
    damping_p = jnp.broadcast_to(jnp.asarray(damping_p, neq.H_pp.dtype), (P,))
    S = _regularised_pose_block(neq, damping_p)
    return jsl.cho_solve(jsl.cho_factor(S, lower=True), -neq.g_p)
