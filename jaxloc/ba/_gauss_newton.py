"""Fixed-iteration damped Gauss–Newton BA as a ``lax.scan``: differentiable, for training.

This is DROID-SLAM's inner BA (the one trained through): each iteration re-centres the
chart at the current estimate, builds the structured normal equations, damps the pose
block with ``ε + λ_rel·diag(H_pp)`` and the depth block with ``η`` (the network's
damping, plus a tiny constant), solves by Schur complement + Cholesky, retracts
``T ← exp(δξ)·T`` and clamps inverse depth from below. With the chart reset every
iteration the η term is pure step damping (DROID's), unlike :func:`jaxloc.ba.solve`,
where it is a proximal term anchored at the solve's start; for one iteration the two
coincide. Gradients flow to poses, depths, targets, weights and η through the
Cholesky solves; visibility masks and the clamp are piecewise constant.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import optimistix as optx

from jaxloc.ba._lm import BAResult, with_prior
from jaxloc.ba._normal import normal_equations, pose_solve, schur_solve
from jaxloc.ba._problem import BAProblem
from jaxloc.ba._residuals import cost_at, edge_jacobians, se3_exp

__all__ = ["gauss_newton"]


def gauss_newton(
    problem: BAProblem,
    *,
    num_iters: int = 2,
    pose_damping: float = 0.1,
    relative_damping: float = 1e-4,
    depth_damping: float = 1e-7,
    motion_only: bool = False,
) -> BAResult:
    """DROID-style fixed-iteration BA of a :class:`BAProblem` (a ``lax.scan``),
    differentiable end to end.

    **Options:**

    - `num_iters`: Gauss–Newton iterations (static).
    - `pose_damping` ε and `relative_damping` λ_rel: pose block ``+= ε + λ_rel diag``
      (DROID-SLAM's ``ep = 0.1``, ``lm = 1e-4``).
    - `depth_damping`: constant added to ``η`` on the depth block.
    - `motion_only`: depths held, only poses updated.

    ``cost`` is the objective of :func:`jaxloc.ba.solve` (η anchored at the input);
    ``result`` is always ``successful``.
    """
    K = problem.num_keyframes
    H, W = problem.shape
    dtype = problem.invdepth.dtype
    zeros_xi = jnp.zeros((K, 6), dtype)
    zeros_d = jnp.zeros((K, H, W), dtype)

    def body(carry, _):
        T_cw, rho = carry
        p = problem.recentred(T_cw, rho)
        jac = edge_jacobians(p, zeros_xi, zeros_d)
        neq = with_prior(normal_equations(jac, p.ii, p.jj, p.free, p.eta.reshape(K, -1), zeros_d.reshape(K, -1)), p, zeros_xi)
        lam_p = pose_damping + relative_damping * jnp.diag(neq.H_pp)
        if motion_only:
            dp = pose_solve(neq.pose_part(), lam_p)
            rho_new = rho
        else:
            dp, dd = schur_solve(neq, lam_p, depth_damping)
            rho_new = jnp.maximum(rho + dd.reshape(K, H, W), p.min_invdepth)
        xi = jnp.where(p.free[:, None], dp.reshape(K, 6), 0.0)
        return (se3_exp(xi) @ T_cw, rho_new), None

    (T_cw, rho), _ = jax.lax.scan(body, (problem.T_cam_world, problem.invdepth), None, length=num_iters)
    cost0 = cost_at(problem, problem.T_cam_world, problem.invdepth)
    return BAResult(
        poses=T_cw.inverse(),
        invdepth=rho,
        result=optx.RESULTS.successful,
        cost=cost_at(problem, T_cw, rho),
        initial_cost=cost0,
        num_steps=jnp.asarray(num_iters),
        num_accepted=jnp.asarray(num_iters),
    )
