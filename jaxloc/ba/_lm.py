"""Levenberg–Marquardt BA through optimistix, with a Schur-complement descent.

optimistix's ``LevenbergMarquardt`` solves the damped step with a dense ``lineax``
solver, which materialises the Jacobian (~41 GB for an 8-keyframe 40×64 window). Here
the same algorithm is assembled from optimistix's parts: :class:`SchurLevenbergMarquardt`
is an ``optx.AbstractGaussNewton`` with optimistix's ``ClassicalTrustRegion`` (the LM
damping update, λ = 1/step size) and :class:`SchurDampedNewtonDescent`, which solves
``(JᵀJ + λI) δ = −Jᵀr`` — exactly ``optx.DampedNewtonDescent``'s step — from the
analytic per-pixel blocks by eliminating the depths (``_normal.schur_solve``).

Variables are scaled, ``y = s ⊙ x`` with ``s = √(μ₀ diag(JᵀJ))`` at the start, so the
trust region's λ·I (λ = 1 at the start) is Marquardt's ``λ μ₀ diag(JᵀJ)`` in the
natural units, whatever the units of poses and depths. Chart: ``T = exp(ξ)·T0``,
``ρ = ρ0 + δρ``, reset at each solve.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import jaxlie
import optimistix as optx
from jaxtyping import Array, ArrayLike, Float, Int, PyTree, Scalar

from jaxloc.ba._normal import NormalEquations, PoseNormalEquations, normal_equations, pose_solve, schur_solve
from jaxloc.ba._prior import add_prior_blocks, prior_residuals
from jaxloc.ba._problem import BAProblem
from jaxloc.ba._residuals import edge_jacobians, residuals, retract

__all__ = [
    "BAResult",
    "SchurDampedNewtonDescent",
    "SchurLevenbergMarquardt",
    "variable_scale",
    "scaled_residuals",
    "solve",
]


class BAResult(eqx.Module):
    """Outcome of a BA solve.

    **Fields:**

    - `poses`: jaxlie SE3 batched (K,), **T_world_cam**.
    - `invdepth`: (K, H, W) inverse depth (1/m), ≥ the lower clamp.
    - `result`: an ``optx.RESULTS`` code. ``successful`` = converged;
      ``nonlinear_max_steps_reached`` is the normal outcome of a fixed step budget;
      anything else means the last accepted iterate is returned unchanged in spirit.
    - `cost`, `initial_cost`: ``½ Σ r²`` (px², weighted, with the η term) at the end
      and at the start.
    - `num_steps`: optimistix steps taken (each evaluates one trial point);
      `num_accepted`: trial points accepted.
    """

    poses: jaxlie.SE3
    invdepth: Float[Array, "K H W"]
    result: optx.RESULTS
    cost: Float[Array, ""]
    initial_cost: Float[Array, ""]
    num_steps: Int[Array, ""]
    num_accepted: Int[Array, ""]


def _no_verbose(**kwargs: Any) -> None:
    del kwargs


def _print_verbose(**kwargs: Any) -> None:
    jax.debug.print(", ".join(f"{name}: {{}}" for name, _ in kwargs.values()), *(v for _, v in kwargs.values()))


def with_prior(neq: NormalEquations, problem: BAProblem, xi: Float[Array, "K 6"]) -> NormalEquations:
    """The normal equations plus the problem's route prior at the increment ξ (if any)."""
    if problem.prior is None:
        return neq
    H_pp, g_p = add_prior_blocks(neq.H_pp, neq.g_p, problem.prior, problem.T_cam_world, xi, problem.free)
    return eqx.tree_at(lambda n: (n.H_pp, n.g_p), neq, (H_pp, g_p))


def variable_scale(
    problem: BAProblem, initial_damping: Float[ArrayLike, ""]
) -> tuple[Float[Array, "K 6"], Float[Array, "K H W"], Float[Array, ""]]:
    """Scales ``s = √(μ₀ diag(JᵀJ))`` at the chart centre (1 where a variable is unseen).

    Returns ``(s_pose (K, 6), s_depth (K, H, W), initial cost ½Σr²)``.
    """
    K = problem.num_keyframes
    H, W = problem.shape
    dtype = problem.invdepth.dtype
    xi0 = jnp.zeros((K, 6), dtype)
    d0 = jnp.zeros((K, H, W), dtype)
    jac = edge_jacobians(problem, xi0, d0)
    neq = with_prior(normal_equations(jac, problem.ii, problem.jj, problem.free, problem.eta.reshape(K, -1), d0.reshape(K, -1)), problem, xi0)
    cost0 = 0.5 * jnp.sum(jac.weight * jac.error**2)
    if problem.prior is not None:
        cost0 = cost0 + 0.5 * jnp.sum(prior_residuals(problem.prior, problem.T_cam_world) ** 2)

    def scale(diag):
        return jnp.where(diag > 0, jnp.sqrt(initial_damping * jnp.where(diag > 0, diag, 1.0)), 1.0)

    s_p = scale(jnp.diag(neq.H_pp)).reshape(K, 6)
    s_d = scale(neq.H_dd).reshape(K, H, W)
    return s_p, s_d, cost0


def scaled_residuals(y: PyTree[Array], args: tuple) -> tuple[Array, ...]:
    """Residuals as a function of the scaled variables: the ``fn`` given to optimistix.

    ``y = (s_p ⊙ ξ, s_d ⊙ δρ)`` and ``args = (problem, s_p, s_d)``, or, motion-only,
    ``y = s_p ⊙ ξ`` and ``args = (problem, s_p)``.
    """
    if len(args) == 3:
        problem, s_p, s_d = args
        yp, yd = y
        r, r_eta = residuals(problem, yp / s_p, yd / s_d)
        out = (r, r_eta)
        xi = yp / s_p
    else:
        problem, s_p = args
        K = problem.num_keyframes
        H, W = problem.shape
        xi = y / s_p
        r, _ = residuals(problem, xi, jnp.zeros((K, H, W), s_p.dtype))
        out = (r,)
    if problem.prior is not None:  # one more leaf: the route prior's (K, 2)
        T_cw, _ = retract(problem, xi, jnp.zeros_like(problem.invdepth))
        out = out + (prior_residuals(problem.prior, T_cw),)
    return out


class _SchurDescentState(eqx.Module):
    system: NormalEquations | PoseNormalEquations
    y: PyTree[Array]
    queries: Int[Array, ""]  # accepted points queried so far


class SchurDampedNewtonDescent(optx.AbstractDescent):
    """Damped Newton (LM) descent solving ``(JᵀJ + λI) δ = −Jᵀr`` by Schur complement.

    Same step as ``optx.DampedNewtonDescent`` (λ = 1/step size) in the scaled variables
    of :func:`scaled_residuals`, computed from the analytic per-pixel Jacobians
    evaluated at the accepted iterate (the ``jac`` operator optimistix passes in is not
    used; the trust region still uses it for the predicted reduction). Depth steps are
    projected so that inverse depth stays ≥ the problem's lower clamp.

    **Fields:** `problem`, `scale_p` (K, 6), `scale_d` (K, H, W), `motion_only` (static:
    depths held, pose-only Cholesky), `max_steps` (static, optional): the solver's step
    budget. Its last step computes a trial point the solver never evaluates, so with
    `max_steps` given that step's system is not formed when every step before it was
    accepted (see `query`); the iterates are bitwise the same.
    """

    problem: BAProblem
    scale_p: Float[Array, "K 6"]
    scale_d: Float[Array, "K H W"]
    motion_only: bool = eqx.field(static=True, default=False)
    max_steps: int | None = eqx.field(static=True, default=None)

    def _system(self, y: PyTree[Array]) -> NormalEquations | PoseNormalEquations:
        p = self.problem
        K = p.num_keyframes
        if self.motion_only:
            xi, drho = y / self.scale_p, jnp.zeros_like(p.invdepth)
        else:
            xi, drho = y[0] / self.scale_p, y[1] / self.scale_d
        jac = edge_jacobians(p, xi, drho)
        neq = with_prior(normal_equations(jac, p.ii, p.jj, p.free, p.eta.reshape(K, -1), drho.reshape(K, -1)), p, xi)
        neq = neq.scaled(self.scale_p.reshape(-1), self.scale_d.reshape(K, -1))
        return neq.pose_part() if self.motion_only else neq

    def init(self, y: PyTree[Array], f_info_struct: Any) -> _SchurDescentState:
        del f_info_struct
        struct = eqx.filter_eval_shape(self._system, y)
        zeros = jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype), struct)
        return _SchurDescentState(zeros, y, jnp.array(0))

    def query(self, y: PyTree[Array], f_info: Any, state: _SchurDescentState) -> _SchurDescentState:
        del f_info
        if self.max_steps is None:
            return _SchurDescentState(self._system(y), y, state.queries + 1)
        # The k-th accepted point (k = queries + 1) is queried at solver step s >= k,
        # before that step's descent. At k = max_steps the step is the last (s = k:
        # every step was accepted) and its descent gives a trial point the solver never
        # evaluates, so the old system is kept: a window's 2 LM updates (3 steps) query
        # 2 systems instead of 3, beside the one `variable_scale` forms. After a
        # rejection the last step's system is still formed (correct, not saved).
        last = state.queries + 1 >= self.max_steps
        system = jax.lax.cond(last, lambda: state.system, lambda: self._system(y))
        return _SchurDescentState(system, y, state.queries + 1)

    def step(self, step_size: Scalar, state: _SchurDescentState) -> tuple[PyTree[Array], optx.RESULTS]:
        # λ = 1/step_size, guarded as in optx.DampedNewtonDescent.
        pred = step_size > jnp.finfo(step_size.dtype).eps
        lam = jnp.where(pred, 1.0 / jnp.where(pred, step_size, 1.0), jnp.finfo(step_size.dtype).max)
        K = self.problem.num_keyframes
        if self.motion_only:
            return pose_solve(state.system, lam).reshape(K, 6), optx.RESULTS.successful
        dp, dd = schur_solve(state.system, lam, lam)
        dd = dd.reshape(self.scale_d.shape)
        # Projected step: ρ0 + (y + δ)/s ≥ ρ_min (DROID clamps inverse depth after each update).
        floor = (self.problem.min_invdepth - self.problem.invdepth) * self.scale_d - state.y[1]
        dd = jnp.maximum(dd, floor)
        # A failed factorisation gives a non-finite trial point: the trust region rejects
        # it and raises λ, so no separate error path is needed.
        return (dp.reshape(K, 6), dd), optx.RESULTS.successful


class SchurLevenbergMarquardt(optx.AbstractGaussNewton):
    """optimistix Levenberg–Marquardt with the structured descent (see module docs).

    **Fields:** `rtol`, `atol`, `norm` (optimistix's Cauchy termination on the scaled
    variables and the residuals), `descent` (a :class:`SchurDampedNewtonDescent`),
    `search` (``optx.ClassicalTrustRegion``), `verbose`.
    """

    rtol: float
    atol: float
    norm: Callable[[PyTree], Scalar]
    descent: SchurDampedNewtonDescent
    search: optx.ClassicalTrustRegion
    verbose: Callable[..., None]

    def __init__(
        self,
        rtol: float,
        atol: float,
        descent: SchurDampedNewtonDescent,
        norm: Callable[[PyTree], Scalar] = optx.rms_norm,
        verbose: bool | Callable[..., None] = False,
    ):
        self.rtol = rtol
        self.atol = atol
        self.norm = norm
        self.descent = descent
        self.search = optx.ClassicalTrustRegion()
        if callable(verbose):
            self.verbose = verbose
        else:
            self.verbose = _print_verbose if verbose else _no_verbose


def solve(
    problem: BAProblem,
    *,
    motion_only: bool = False,
    max_steps: int = 10,
    rtol: float = 1e-3,
    atol: float = 1e-3,
    initial_damping: float = 1e-3,
    norm: Callable[[PyTree], Scalar] = optx.rms_norm,
) -> BAResult:
    """Dense BA of a keyframe window (a :class:`BAProblem`, :func:`make_problem`), LM via optimistix.

    Minimises ``½ Σ_e Σ_px w ‖π(T_j T_i⁻¹ X_i(ρ)) − target‖² + ½ Σ η (ρ − ρ_init)²``
    over the free poses and all inverse depths, with the Schur-structured LM of
    :class:`SchurLevenbergMarquardt`. Jittable (the options are static: wrap in
    ``eqx.filter_jit``); never raises on a failed solve — read ``result``.

    **Options:**

    - `motion_only`: inverse depths held, only the free poses move; the pose system
      (6K) is solved by Cholesky inside the same LM. Tracking a frame against
      keyframes: give it a slot, edges keyframe → frame with the keyframes' depths,
      ``free`` True only on its slot (and ``min_invdepth=0`` in the problem: the
      keyframes' depths are taken as they are).
    - `max_steps`: optimistix steps (each evaluates one trial point; the first only
      evaluates the start, so ``max_steps = n + 1`` allows n updates).
    - `rtol`, `atol`: Cauchy termination (RMS of scaled-variable and residual changes).
    - `initial_damping`: μ₀, the initial LM damping relative to ``diag(JᵀJ)``.
    - `norm`: the norm of the termination test.

    **Returns:** a :class:`BAResult` (poses as **T_world_cam**).
    """
    K = problem.num_keyframes
    s_p, s_d, cost0 = variable_scale(problem, initial_damping)
    descent = SchurDampedNewtonDescent(problem, s_p, s_d, motion_only=motion_only, max_steps=max_steps)
    solver = SchurLevenbergMarquardt(rtol, atol, descent, norm=norm)
    dtype = problem.invdepth.dtype
    if motion_only:
        y0 = jnp.zeros((K, 6), dtype)
        args = (problem, s_p)
    else:
        y0 = (jnp.zeros((K, 6), dtype), jnp.zeros_like(problem.invdepth))
        args = (problem, s_p, s_d)
    sol = optx.least_squares(scaled_residuals, solver, y0, args, max_steps=max_steps, throw=False)
    if motion_only:
        xi, drho = sol.value / s_p, jnp.zeros_like(problem.invdepth)
    else:
        xi, drho = sol.value[0] / s_p, sol.value[1] / s_d
    T_cw, rho = retract(problem, xi, drho)
    residual = sol.state.f_info.residual
    cost = 0.5 * sum(jnp.sum(r**2) for r in jax.tree_util.tree_leaves(residual))
    return BAResult(
        poses=T_cw.inverse(),
        invdepth=jnp.maximum(rho, problem.min_invdepth),
        result=sol.result,
        cost=cost,
        initial_cost=cost0,
        num_steps=jnp.asarray(sol.stats["num_steps"]),
        num_accepted=jnp.asarray(sol.state.num_accepted_steps),
    )


