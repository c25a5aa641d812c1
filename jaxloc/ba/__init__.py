"""Dense bundle adjustment (DROID-SLAM's factor graph) with Schur-structured LM in optimistix.

Layout (K keyframes, E edges, feature maps H × W; shapes static, padded edges weigh 0):

- `poses`: jaxlie ``SE3`` batched (K,), **T_world_cam** (camera → world; world = the
  first left camera). Internally ``T_cam_world`` with updates ``exp(ξ)·T`` (ξ = (v, ω)).
- `invdepth`: (K, H, W) inverse depth, 1/m, at feature resolution.
- `cam`: :class:`jaxloc.geometry.Pinhole` at feature resolution; `baseline`: metres.
- `ii`, `jj`: (E,) int, edge i → j; `is_stereo`: (E,) bool, edge i → right camera of
  i (then ``jj == ii``; constrains depth only, fixes metric scale).
- `target`: (E, H, W, 2) pixel coordinates in frame j; `weight`: (E, H, W, 2) ≥ 0.
- `eta`: (K, H, W) depth damping (the network's), a proximal term ``½ η (ρ − ρ_init)²``.
- `n_fixed` (static int): the first poses are held (gauge); `pose_mask` (K,): False =
  empty slot, held and regularised; `free` (K,): optional, False = held.

A window is one :class:`BAProblem` pytree, built once by :func:`make_problem` from the
layout above; the solvers take it and their own options (all jittable, none jitted —
wrap in ``eqx.filter_jit``)::

    problem = ba.make_problem(poses, invdepth, cam, baseline, ii, jj, is_stereo, target, weight, eta)
    res = ba.solve(problem, max_steps=5)

- :func:`solve` → :class:`BAResult` — LM through ``optx.least_squares`` with
  :class:`SchurLevenbergMarquardt` (optimistix's Gauss–Newton + ``ClassicalTrustRegion``
  + :class:`SchurDampedNewtonDescent`), ``throw=False``: read ``result``;
  ``motion_only=True``: depths held, only free poses move (tracking).
- :func:`gauss_newton` — fixed-iteration damped GN as a ``lax.scan`` (DROID's inner BA),
  differentiable, for training.

A :class:`RoutePrior` (``make_problem(..., prior=...)``) adds ground-plane cross-track
and heading residuals per keyframe against a road polyline (along-track free); they
add 6×6 blocks to the pose block, so the Schur structure stays.

Building blocks: :func:`make_problem` / :class:`BAProblem`, :func:`residuals`,
:func:`cost`, :func:`edge_jacobians` (analytic per-pixel blocks), :func:`normal_equations`,
:func:`schur_solve`; :func:`synthetic_window` for tests and benchmarks.
"""

from jaxloc.ba._gauss_newton import gauss_newton as gauss_newton
from jaxloc.ba._lm import (
    BAResult as BAResult,
    SchurDampedNewtonDescent as SchurDampedNewtonDescent,
    SchurLevenbergMarquardt as SchurLevenbergMarquardt,
    scaled_residuals as scaled_residuals,
    solve as solve,
    variable_scale as variable_scale,
)
from jaxloc.ba._normal import (
    NormalEquations as NormalEquations,
    PoseNormalEquations as PoseNormalEquations,
    normal_equations as normal_equations,
    pose_solve as pose_solve,
    schur_solve as schur_solve,
)
from jaxloc.ba._prior import (
    RoutePrior as RoutePrior,
    make_route_prior as make_route_prior,
    prior_residuals as prior_residuals,
    robust_weight as robust_weight,
)
from jaxloc.ba._problem import DEFAULT_MIN_INVDEPTH as DEFAULT_MIN_INVDEPTH, BAProblem as BAProblem, make_problem as make_problem
from jaxloc.ba._residuals import (
    EdgeJacobians as EdgeJacobians,
    cost as cost,
    cost_at as cost_at,
    edge_jacobians as edge_jacobians,
    left_jacobian as left_jacobian,
    residuals as residuals,
    retract as retract,
    se3_exp as se3_exp,
    warp as warp,
)
from jaxloc.ba._synthetic import (
    SyntheticWindow as SyntheticWindow,
    synthetic_window as synthetic_window,
    window_edges as window_edges,
)
