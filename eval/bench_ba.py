"""Benchmark: Schur-structured LM dense BA (jaxloc.ba.solve) vs scipy.optimize.least_squares.

The window benchmarked: 8 keyframes × 40×64 inverse depths, edges |i − j| ≤ 2 (26 edges,
133k residuals, ~20.5k unknowns), 0.5 px target noise, 5 % outliers at weight 0.01,
poses perturbed by ~6 cm / 1.7°, inverse depths by 10 % (log-normal).

Reports compile time and run time separately (median of repeats), the final cost, and
the same problem solved by ``scipy.optimize.least_squares`` (trf, sparse Jacobian given
analytically, lsmr, x_scale='jac') in the same run. Both final costs are evaluated by
the same float64 cost function. The last line is one JSON object.

    python eval/bench_ba.py [--keyframes 8 --height 40 --width 64 --seed 0 --stereo]
"""

from __future__ import annotations

import json
import os
import platform
import statistics
import sys
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy
import scipy.optimize
import scipy.sparse

import jaxloc.ba as ba
from jaxloc.cli import Parser, script


def _solver(max_steps: int):
    @eqx.filter_jit
    def run(w):
        problem = ba.make_problem(
            w.poses_init, w.invdepth_init, w.cam, w.baseline, w.ii, w.jj, w.is_stereo, w.target, w.weight, w.eta, n_fixed=1
        )
        return ba.solve(problem, max_steps=max_steps)

    return run


def _timed(fn, w, repeats: int):
    t0 = time.perf_counter()
    compiled = fn.lower(w).compile() if hasattr(fn, "lower") else None
    compile_s = time.perf_counter() - t0
    call = compiled if compiled is not None else fn
    out = jax.block_until_ready(call(w))  # warm-up (and first run)
    times, cpu = [], []
    for _ in range(repeats):
        t0, c0 = time.perf_counter(), time.process_time()
        out = jax.block_until_ready(call(w))
        times.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return out, compile_s, statistics.median(times), statistics.median(cpu)


def _scipy_problem(w64: ba.SyntheticWindow, n_fixed: int):
    """fun/jac over x = (ξ of free poses, all δρ), float64, from jaxloc's analytic blocks."""
    problem = ba.make_problem(
        w64.poses_init, w64.invdepth_init, w64.cam, w64.baseline, w64.ii, w64.jj, w64.is_stereo,
        w64.target, w64.weight, w64.eta, n_fixed=n_fixed,
    )  # fmt: skip
    K, H, W = w64.invdepth_init.shape
    N = H * W
    E = int(w64.ii.shape[0])
    free = np.arange(K) >= n_fixed
    n_free = int(free.sum())
    col_of_pose = -np.ones(K, int)
    col_of_pose[free] = np.arange(n_free) * 6
    n_pose = 6 * n_free

    def split(x):
        xi = np.zeros((K, 6))
        xi[free] = x[:n_pose].reshape(n_free, 6)
        return jnp.asarray(xi), jnp.asarray(x[n_pose:].reshape(K, H, W))

    @jax.jit
    def fun_j(xi, d):
        r, r_eta = ba.residuals(problem, xi, d)
        return jnp.concatenate([r.ravel(), r_eta.ravel()])

    @jax.jit
    def jac_j(xi, d):
        J = ba.edge_jacobians(problem, xi, d)
        sw = jnp.sqrt(J.weight)
        return sw[..., None] * J.J_i, sw[..., None] * J.J_j, sw * J.J_d, jnp.sqrt(problem.eta).ravel()

    # Sparsity pattern (fixed): edge rows (e, n, c) → 6 cols of pose ii, 6 of pose jj, 1 depth.
    ii, jj = np.asarray(w64.ii), np.asarray(w64.jj)
    rows = np.arange(E * N * 2).reshape(E, N, 2)
    rows6 = np.broadcast_to(rows[..., None], (E, N, 2, 6))
    cols_i = np.broadcast_to((col_of_pose[ii])[:, None, None, None] + np.arange(6), (E, N, 2, 6))
    cols_j = np.broadcast_to((col_of_pose[jj])[:, None, None, None] + np.arange(6), (E, N, 2, 6))
    keep_i = np.broadcast_to(free[ii][:, None, None, None], (E, N, 2, 6))
    keep_j = np.broadcast_to(free[jj][:, None, None, None], (E, N, 2, 6))
    cols_d = np.broadcast_to(n_pose + ii[:, None, None] * N + np.arange(N)[None, :, None], (E, N, 2))
    prior_rows = E * N * 2 + np.arange(K * N)
    prior_cols = n_pose + np.arange(K * N)
    all_rows = np.concatenate([rows6[keep_i], rows6[keep_j], rows.ravel(), prior_rows])
    all_cols = np.concatenate([cols_i[keep_i], cols_j[keep_j], cols_d.ravel(), prior_cols])
    shape = (E * N * 2 + K * N, n_pose + K * N)

    def fun(x):
        return np.asarray(fun_j(*split(x)))

    def jac(x):
        Ji, Jj, Jd, pe = (np.asarray(a) for a in jac_j(*split(x)))
        vals = np.concatenate([Ji[keep_i], Jj[keep_j], Jd.ravel(), pe])
        return scipy.sparse.csr_matrix((vals, (all_rows, all_cols)), shape=shape)  # duplicates summed

    return problem, fun, jac, split, shape


def _pose_error(est, gt):
    d = np.asarray((est.inverse() @ gt).log())
    return float(np.linalg.norm(d[:, :3], axis=1).max()), float(np.rad2deg(np.linalg.norm(d[:, 3:], axis=1)).max())


@script
def main(argv: list[str] | None = None) -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--keyframes", type=int, default=8)
    ap.add_argument("--height", type=int, default=40)
    ap.add_argument("--width", type=int, default=64)
    ap.add_argument("--radius", type=int, default=2)
    ap.add_argument("--stereo", action="store_true", help="add one stereo edge per keyframe")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--max-steps", type=int, default=20)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--scipy-ftol", type=float, default=1e-10)
    args = ap.parse_args(argv)
    print(f"seed={args.seed}")
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind} ({platform.processor() or platform.machine()}, "
          f"{os.cpu_count()} cpus visible, affinity {len(os.sched_getaffinity(0))}); scipy {scipy.__version__}")  # fmt: skip

    kw = dict(radius=args.radius, stereo=args.stereo, noise_px=0.5, outlier_fraction=0.05, outlier_weight=0.01)
    w = ba.synthetic_window(args.seed, args.keyframes, args.height, args.width, **kw)
    K, H, W = w.invdepth_init.shape
    E = int(w.ii.shape[0])
    print(f"window: {K} keyframes × {H}×{W}, {E} edges, {E * H * W * 2} residuals, {6 * (K - 1) + K * H * W} unknowns")

    res, compile_s, solve_s, solve_cpu = _timed(_solver(args.max_steps), w, args.repeats)
    # 3 optimistix steps = 2 LM updates (the first step only evaluates the start).
    res2, compile2_s, two_s, two_cpu = _timed(_solver(3), w, args.repeats)

    with jax.enable_x64(True):
        w64 = ba.synthetic_window(args.seed, args.keyframes, args.height, args.width, dtype=jnp.float64, **kw)
        problem, fun, jac, split, shape = _scipy_problem(w64, 1)
        x0 = np.zeros(shape[1])
        fun(x0), jac(x0)  # compile the JAX callbacks outside the timing
        # The same feasible set as jaxloc's projected steps: ρ ≥ the lower clamp (without
        # it, trf can push ρ < 0, where the pixel stops being visible and leaves the cost).
        n_pose = shape[1] - problem.invdepth.size
        lower = np.concatenate([np.full(n_pose, -np.inf), float(problem.min_invdepth) - np.asarray(problem.invdepth).ravel()])
        t0 = time.perf_counter()
        sp = scipy.optimize.least_squares(
            fun, x0, jac=jac, bounds=(lower, np.inf), method="trf", tr_solver="lsmr", x_scale="jac",
            ftol=args.scipy_ftol, xtol=1e-12, gtol=1e-12, max_nfev=200,
        )  # fmt: skip
        scipy_s = time.perf_counter() - t0
        cost_fn = jax.jit(ba.cost_at)
        T_cw_ours = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), res.poses.inverse())
        cost = float(cost_fn(problem, T_cw_ours, jnp.asarray(res.invdepth, jnp.float64)))
        T2 = jax.tree_util.tree_map(lambda a: jnp.asarray(a, jnp.float64), res2.poses.inverse())
        cost_two = float(cost_fn(problem, T2, jnp.asarray(res2.invdepth, jnp.float64)))
        xi_s, d_s = split(sp.x)
        T_cw_s, rho_s = ba.retract(problem, xi_s, d_s)
        scipy_cost = float(cost_fn(problem, T_cw_s, rho_s))
        initial_cost = float(cost_fn(problem, problem.T_cam_world, problem.invdepth))
        scipy_err = _pose_error(T_cw_s.inverse(), w64.poses_gt)
        print(f"scipy: {int((np.asarray(rho_s) < 2 * float(problem.min_invdepth)).sum())} inverse depths at the clamp; "
              f"jaxloc: {int((np.asarray(res.invdepth) < 2 * float(problem.min_invdepth)).sum())}")  # fmt: skip

    ours_err = _pose_error(res.poses, w.poses_gt)
    init_err = _pose_error(w.poses_init, w.poses_gt)
    out = {
        "device": jax.devices()[0].device_kind,
        "cpus": len(os.sched_getaffinity(0)),
        "jax": jax.__version__,
        "keyframes": K,
        "height": H,
        "width": W,
        "edges": E,
        "residuals": E * H * W * 2,
        "compile_s": round(compile_s, 3),
        "solve_s": round(solve_s, 4),
        "solve_cpu_s": round(solve_cpu, 4),
        "load_avg_1min": os.getloadavg()[0],
        "steps": int(res.num_steps),
        "result": str(res.result).split("<")[-1].rstrip(">") or "successful",
        "two_updates_s": round(two_s, 4),
        "two_updates_cpu_s": round(two_cpu, 4),
        "two_updates_compile_s": round(compile2_s, 3),
        "two_updates_cost": cost_two,
        "scipy_s": round(scipy_s, 3),
        "scipy_nfev": int(sp.nfev),
        "scipy_status": int(sp.status),
        "speedup_vs_scipy": round(scipy_s / solve_s, 1),
        "initial_cost": initial_cost,
        "cost": cost,
        "scipy_cost": scipy_cost,
        "cost_rel_diff": (cost - scipy_cost) / scipy_cost,
        "pose_err_init_m_deg": init_err,
        "pose_err_m_deg": ours_err,
        "scipy_pose_err_m_deg": scipy_err,
    }
    print(f"jaxloc LM: compile {compile_s:.2f} s, solve {solve_s * 1e3:.1f} ms wall / {solve_cpu * 1e3:.1f} ms CPU "
          f"({out['steps']} steps), 2 updates {two_s * 1e3:.1f} ms wall / {two_cpu * 1e3:.1f} ms CPU; "
          f"cost {initial_cost:.1f} → {cost:.3f} (2 updates: {cost_two:.3f}); load avg {os.getloadavg()[0]:.1f}")  # fmt: skip
    print(f"scipy trf/lsmr: {scipy_s:.2f} s ({sp.nfev} evaluations), cost {scipy_cost:.3f}; "
          f"speedup {out['speedup_vs_scipy']}×, cost rel. diff {out['cost_rel_diff']:+.2e}")  # fmt: skip
    print(json.dumps(out))


if __name__ == "__main__":
    sys.exit(main())
