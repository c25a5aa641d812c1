"""Benchmark: GRP + heuristics overhead per frame.

Times the per-frame transitions the scanned step will run — keyframe_step (threshold,
mode, rest, max gap), the constant-acceleration speed, anticipate (route match over N
points, GRP and constant-velocity predictions, CGRP), check_turn and the keyframe-history
update — inside one jitted lax.scan over a synthetic drive, i.e. the way the pipeline
runs them (one top-level jit, no jit inside the body). Compile and run time are reported
separately; pass --mds-ms to get the "% of the MDS step" figure against a measured step time.

With ``--route-prior SEQ_DIR`` it measures the route prior's overhead instead, inside the
real step: MDS (configs/mds.yaml) and MDS+RP (configs/mds_rp.yaml) run the step through
``slam.run_frames`` with the host-loop driver (the CPU path ``jaxloc run`` takes: the
keyframe or tracking half chosen on the host) over the same frames of the sequence (its own route), after the same
warm-up; keyframes and tracked frames are timed apart (a per-kind median, so the two
methods' different keyframe counts do not enter) and combined with MDS's keyframe
fraction into the per-frame overhead in % of the MDS step (target ≤ 5 %).

    .venv/bin/python eval/bench_grp.py [--frames 2000] [--route-km 2] [--repeats 5] [--mds-ms X]
    .venv/bin/python eval/bench_grp.py --route-prior SEQ_DIR [--frames 64]
"""

from __future__ import annotations

import platform
import sys
import time

import jax
import jax.numpy as jnp
import jaxlie
import numpy as np

from jaxloc import grp, heuristics
from jaxloc.cli import Parser, script


def drive(frames: int, hz: float, seed: int):
    """A drive with alternating straights and 90° turns, speed varying, at `hz`."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / hz
    t = np.arange(frames) * dt
    speed = 8.0 + 2.0 * np.sin(2 * np.pi * t / 20.0)
    s = np.concatenate([[0.0], np.cumsum(speed[:-1] * dt)])
    # curvature: ±1/15 on 23.6 m arcs every 100 m
    ss = np.linspace(0, s[-1] + 50, 200001)
    kappa = np.where((ss % 100.0) > 76.4, np.where((ss // 100) % 2 == 0, 1 / 15, -1 / 15), 0.0)
    psi = np.concatenate([[0.0], np.cumsum(kappa[:-1] * np.diff(ss))])
    x = np.concatenate([[0.0], np.cumsum(np.sin(psi[:-1]) * np.diff(ss))])
    z = np.concatenate([[0.0], np.cumsum(np.cos(psi[:-1]) * np.diff(ss))])
    fx, fz, fpsi = (np.interp(s, ss, a) for a in (x, z, psi))
    T = jaxlie.SE3.from_rotation_and_translation(
        jaxlie.SO3.from_y_radians(jnp.asarray(fpsi, jnp.float32)),
        jnp.asarray(np.stack([fx, np.zeros_like(fx), fz], -1), jnp.float32),
    )
    route_xy = np.stack([np.interp(np.arange(0, ss[-1], 5.0), ss, a) for a in (x, z)], -1) + rng.normal(0, 0.3, (1, 2))
    conf = np.clip(0.08 + 0.05 * np.sin(t / 3.0) + rng.normal(0, 0.01, frames), 0.0, 1.0)
    flow = np.abs(rng.normal(2.2, 0.6, frames))
    return T, jnp.asarray(t, jnp.float32), jnp.asarray(conf, jnp.float32), jnp.asarray(flow, jnp.float32), route_xy


def make_scan(gparams, hparams, route):
    def body(carry, frame):
        hist, heur = carry
        W, t, conf, flow = frame
        T_est = jaxlie.SE3(W)  # stands in for the BA result of this frame
        speed = grp.constant_acceleration_speed(gparams, hist, t)
        heur, dec = heuristics.keyframe_step(hparams, heur, conf, flow, t, speed)
        pred = grp.anticipate(gparams, route, hist, t)
        T_prev, _ = grp.history_last(hist)
        turn = heuristics.check_turn(hparams, T_est, T_prev, pred.T_world_cam)
        pushed = grp.history_push(hist, turn.T_world_cam, t, replace_last=turn.cull_previous)
        hist = jax.tree.map(lambda a, b: jnp.where(dec.is_keyframe, a, b), pushed, hist)
        out = (pred.T_world_cam.wxyz_xyz, pred.used_grp, dec.is_keyframe, dec.threshold, dec.mode, turn.replaced)
        return (hist, heur), out

    @jax.jit
    def run(W, t, conf, flow):
        carry = (grp.history_init(jaxlie.SE3(W[0]), t[0]), heuristics.heuristics_init(t[0]))
        return jax.lax.scan(body, carry, (W, t, conf, flow))[1]

    return run


def route_prior_overhead(seq_dir: str, frames: int, warmup: int = 24) -> None:
    """MDS vs MDS+RP step times per keyframe and per tracked frame (see the docstring)."""
    from jaxloc import slam

    cfgs = [slam.load_method_config(f"configs/{n}.yaml") for n in ("mds", "mds_rp")]
    seq = slam.open_for_method(seq_dir, cfgs[0])
    route = slam.resolve_route(seq, cfgs[1]).route
    n = warmup + frames
    chunk = seq.read_chunk(0, n, pad=False)
    h8, w8 = cfgs[0].height // 8, cfgs[0].width // 8
    data = slam.FrameData(
        left=jnp.asarray(chunk.left), right=jnp.asarray(chunk.right), t=jnp.asarray(chunk.times - chunk.times[0], jnp.float32),
        present=jnp.asarray(chunk.valid), gt_pose=jnp.zeros((n, 7), jnp.float32), gt_invdepth=jnp.zeros((n, h8, w8), jnp.float32),
        diff_prev=jnp.asarray(slam.frame_differences(np.asarray(chunk.left), np.asarray(chunk.right), None)),
    )  # fmt: skip
    runs = []
    for cfg in cfgs:
        pipe = slam.make_pipeline(cfg, seq.rig)
        runs.append([cfg, pipe, cfg.to_params(), slam.init_state(pipe, jax.tree.map(lambda x: x[0], data)), [], []])
    for k in range(n):  # the two methods frame by frame, so a busy machine slows both alike
        f = jax.tree.map(lambda x: x[k], data)
        for run in runs:
            cfg, pipe, params, state, t_kf, t_tr = run
            t0 = time.perf_counter()
            state, o = slam.run_frames(pipe, params, route, state, jax.tree.map(lambda x: x[None], f), driver="loop")
            o = jax.block_until_ready(o)
            dt = time.perf_counter() - t0
            run[3] = state
            if k >= warmup:
                (t_kf if bool(o.is_keyframe[0]) else t_tr).append(dt)
    res = {}
    for cfg, _, _, _, t_kf, t_tr in runs:
        res[cfg.name] = (float(np.median(t_kf)) * 1e3, float(np.median(t_tr)) * 1e3, len(t_kf) / frames)
        print(f"{cfg.name}: keyframe {res[cfg.name][0]:.1f} ms (n={len(t_kf)}), tracked frame {res[cfg.name][1]:.1f} ms (n={len(t_tr)})")
    (kf0, tr0, f0), (kf1, tr1, _) = res["MDS"], res["MDS+RP"]
    mds = f0 * kf0 + (1 - f0) * tr0
    rp = f0 * kf1 + (1 - f0) * tr1
    print(f"per frame at MDS's keyframe fraction {f0:.2f}: MDS {mds:.1f} ms, MDS+RP {rp:.1f} ms: "
          f"overhead {100 * (rp - mds) / mds:+.1f} % (target <= 5 %)")  # fmt: skip


@script
def main(argv: list[str] | None = None) -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--hz", type=float, default=10.0)
    ap.add_argument("--route-points", type=int, default=0, help="padded route size N (0 = fit the drive)")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mds-ms", type=float, default=None, help="MDS step time (ms/frame) for the overhead in percent")
    ap.add_argument("--route-prior", metavar="SEQ_DIR", default=None, help="measure the route prior's overhead in the step on this sequence")
    args = ap.parse_args(argv)
    if args.route_prior:
        route_prior_overhead(args.route_prior, args.frames if args.frames != 2000 else 64)
        return
    print(f"seed={args.seed}")

    T, t, conf, flow, route_xy = drive(args.frames, args.hz, args.seed)
    route = grp.prepare_route(route_xy, 0.5, 6.0, args.route_points)
    gparams = grp.GrpConfig(conservative=True).to_params()
    hparams = heuristics.HeuristicsConfig().to_params()
    run = make_scan(gparams, hparams, route)

    t0 = time.perf_counter()
    compiled = run.lower(T.wxyz_xyz, t, conf, flow).compile()
    compile_s = time.perf_counter() - t0
    out = jax.block_until_ready(compiled(T.wxyz_xyz, t, conf, flow))  # warm-up
    times = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(T.wxyz_xyz, t, conf, flow))
        times.append(time.perf_counter() - t0)
    best = min(times)
    ms = 1e3 * best / args.frames
    dev = jax.devices()[0]
    print(f"jax {jax.__version__} on {dev.platform} ({dev.device_kind}), python {platform.python_version()}")
    print(f"frames {args.frames}, route N={route.size} (valid {int(route.count)}, {float(route.length) / 1e3:.2f} km)")
    print(f"keyframes {int(out[2].sum())}, GRP predictions {int(out[1].sum())}, replaced {int(out[5].sum())}")
    print(f"compile {compile_s:.2f} s; run best {best * 1e3:.1f} ms of {args.repeats}, median {np.median(times) * 1e3:.1f} ms")
    print(f"GRP+H transitions: {ms:.4f} ms/frame (target <= 0.65 ms/frame; paper 6.45 ms)")
    if args.mds_ms:
        print(f"overhead vs MDS step {args.mds_ms:.2f} ms/frame: {100 * ms / args.mds_ms:.2f} % (target <= 5 %)")
    else:
        print("overhead in % of the MDS step: n/a (no MDS step yet; pass --mds-ms or see eval/bench_pipeline.py)")


if __name__ == "__main__":
    sys.exit(main())
