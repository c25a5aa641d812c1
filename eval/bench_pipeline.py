"""Benchmark: the scanned VO pipeline.

1. **Speed** — ms/frame and frames/s of one method at a working resolution (default
   192×640), compile time separate, for the learned source (or `--source oracle`), on a
   synthetic sequence streamed from disk in chunks exactly as `jaxloc run` does.
2. **GRP+H overhead** — the same frames through MDS and MDS+CGRP+H in one run; the
   difference per frame in ms and in % of the MDS step.
3. **Profile** — time of the step's parts, each compiled on its own at the same shapes:
   encoder (features + context of a stereo pair), correlation pyramid (one edge),
   update (one iteration, one edge; and over the edges a keyframe updates, alone and
   with the next frame's encoder dispatched beside it, which shows whether overlapping
   the two would use a free core), motion-only BA (tracking), windowed BA (K
   keyframes, 2 LM updates), bookkeeping (the rest of a frame, by difference).
5. **Compile cache** — `jaxloc run` of configs/mds.yaml twice, each in a fresh process,
   on `--compile-seq` (default ../shared/data/kitti_clip) with an empty persistent cache
   (jaxloc/compile_cache.py): the first run's compile time against the second's, both as
   metrics.json reports them (tracing, lowering and compiling or loading, measured).
4. **Memory** — peak RSS of a run over `--rss-frames` (default 1000 and 4000) frames of an
   analytic-world sequence, each in a fresh subprocess; the ratio must be ≤ 1.05 (the
   state is fixed-size and frames stream: memory is O(1) in sequence length).
7. **Trace** (`--profile DIR`) — a second run of `configs/mds.yaml` (with the
   `--real-compare` overrides) on `--real-seq` under ``jax.profiler``; the trace stays in
   DIR (TensorBoard or Perfetto read it), with the optimised programs XLA dumps
   (DIR/hlo). Printed, in ms per frame summed over the threads: the XLA:CPU thunks' self
   time by kind (convolutions, matrix products, gathers and scatters, layout copies,
   other fused loops), the executor threads' waits and the host's time; then the XLA
   work by the step's part, read from the named scopes of jaxloc/slam/_step.py
   (encoder; tracking / keyframe × correlation, update, BA). Tracing every thunk slows
   the run (about 2.5× on `kitti_clip`), so the shares are the finding, not the times.
6. **Real sequence** — `configs/mds.yaml` (its own working resolution) on `--real-seq`
   (default ../shared/data/kitti_clip) through `jaxloc eval --repeats K` (repeat k starts
   k frames later, with sensor-level noise): the median and range of ms/frame (keyframes
   included, compile excluded), frames/s and ATE; with `--real-compare KEY=VALUE ...` the
   same for the config with those overrides, the reference a change is measured against
   (the flag repeated: one variant each, in one bench).

8. **Work** (`--flops`) — XLA's cost analysis of the compiled step's halves for
   `configs/mds.yaml` (with the `--real-compare` overrides) on `--real-seq`: GFLOP of
   tracking a frame (``decide``) and of the keyframe branch, and of a frame at the
   sequence's keyframe fraction (one run). Counted, not timed: it does not move with
   the machine. Beside it, the machine's dense f32 matrix-product rate in XLA, and the
   frame rate that the FLOPs alone would allow at that rate (an upper bound).

    .venv/bin/python eval/bench_pipeline.py [--source learned|oracle] [--height 192 --width 640]
        [--frames 96] [--rss-frames 1000 4000] [--skip-rss] [--skip-profile] [--rss-only]
        [--compile-only [--compile-seq DIR]]
        [--real-only [--real-seq DIR] [--real-repeats 5] [--real-compare KEY=VALUE ...] ...]
        [--profile DIR [--real-seq DIR] [--real-compare KEY=VALUE ...]]
        [--flops [--real-seq DIR] [--real-compare KEY=VALUE ...]]

``--rss-only`` runs part 4 alone (the learned source's 5 000 frames take hours on CPU;
the speed parts are not needed for the memory figure).

The last line is one JSON object with every figure.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import platform
import resource
import subprocess
import sys
import tempfile
import time

import numpy as np

from jaxloc.cli import Parser, script

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _analytic_sequence(out: pathlib.Path, n: int, h: int, w: int) -> pathlib.Path:
    """A drive through the analytic test world (ground + wall), with depth_0/, on disk."""
    sys.path.insert(0, str(ROOT / "tests"))
    from slam_scene import drive, scene_invdepth  # the same world the tests use

    from jaxloc import geometry as g
    from jaxloc.data import SequenceWriter
    from jaxloc.slam import write_depth

    if (out / "times.txt").exists() and len((out / "times.txt").read_text().split()) == n:
        return out
    rig = g.StereoRig(g.Pinhole(0.8 * w / 2, 0.8 * w / 2, w / 2 - 0.5, h / 2 - 0.5), 0.24, h, w)
    rng = np.random.default_rng(0)
    base_l = rng.uniform(0.1, 0.9, (h, w)).astype(np.float32)
    base_r = rng.uniform(0.1, 0.9, (h, w)).astype(np.float32)
    (out / "depth_0").mkdir(parents=True, exist_ok=True)
    # a loop: the drive of the tests, repeated with its end pose as the next start
    poses = drive(n, 16.0)
    with SequenceWriter(out, rig, overwrite=True) as wr:
        for k, T in enumerate(poses):
            wr.add(np.roll(base_l, k, 1), np.roll(base_r, k, 1), k / 16.0, np.asarray(T.as_matrix(), np.float64))
            inv = scene_invdepth(T, rig.cam, h, w)
            write_depth(out / "depth_0" / f"{k:06d}.png", np.where(inv > 0, 1.0 / np.maximum(inv, 1e-9), 0.0))
    return out


def _rss_child(seq: str, source: str, h: int, w: int) -> None:
    from jaxloc.slam import FrontendConfig, MethodConfig, run_sequence
    from jaxloc.slam import open_for_method

    cfg = MethodConfig(source=source, height=h, width=w, chunk=32,
                       frontend=FrontendConfig(track_rounds=1, flow_ref_width=0.0, prediction_init="always"))
    seq_ = open_for_method(seq, cfg)
    r = run_sequence(seq_, cfg)
    peak_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    print(json.dumps({"frames": len(r.times), "peak_rss_mb": peak_mb, "ms_per_frame": r.ms_per_frame}))


def _time(f, *args, repeats=5):
    import jax

    out = f(*args)
    jax.block_until_ready(out)
    t = time.perf_counter()
    for _ in range(repeats):
        out = f(*args)
    jax.block_until_ready(out)
    return 1000.0 * (time.perf_counter() - t) / repeats


def _profile(cfg, seq) -> dict:
    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import jaxlie

    from jaxloc import ba
    from jaxloc.geometry import pixel_grid
    from jaxloc.slam import LearnedSource, active_edge_count, make_pipeline

    pipe = make_pipeline(cfg, seq.rig)
    src = pipe.source
    left, right = (jnp.asarray(x) for x in seq.frame(0))
    h, w = cfg.height // 8, cfg.width // 8
    res = {}
    if isinstance(src, LearnedSource):
        m = src.model
        encode = eqx.filter_jit(lambda a, b: (m.encode_features(jnp.stack([a, b])), m.encode_context(a[None])))
        res["encoder_ms"] = _time(encode, left, right)
        f = m.encode_features(jnp.stack([left, right]))
        res["correlation_ms"] = _time(eqx.filter_jit(lambda a, b: m.corr_pyramid(a[None], b[None])), f[0], f[1])
        pyr = m.corr_pyramid(f[0][None], f[1][None])
        net, ctx = m.encode_context(left[None])
        grid = pixel_grid(h, w)
        # what the VO reads of an update: the convex-upsampling mask is not computed there
        update = eqx.filter_jit(lambda p, n, i, c: (lambda o: (o.net, o.delta, o.confidence, o.eta))(m.update_step(p, n, i, grid, c)))
        res["update_ms"] = _time(update, pyr, net, ctx, grid[None])
        # one iteration over the edges a keyframe updates, and the same with the next
        # frame's encoder dispatched beside it: well below the sum, overlapping them pays
        fe = cfg.frontend
        n_act = active_edge_count(fe.buffer_size, fe.edge_radius, fe.stereo_edges, fe.active_keyframes)
        many = lambda x: jnp.broadcast_to(x, (n_act,) + x.shape[1:])  # noqa: E731
        edges = (m.corr_pyramid(many(f[0][None]), many(f[1][None])), many(net), many(ctx), many(grid[None]))
        res["update_keyframe_edges_ms"] = _time(update, *edges)
        res["encoder_beside_update_ms"] = _time(lambda: (update(*edges), encode(left, right)))
    K = cfg.frontend.buffer_size
    E = len(pipe.ii)
    poses = jaxlie.SE3.exp(jnp.zeros((K, 6)).at[:, 2].set(jnp.arange(K) * 0.5))
    inv = jnp.full((K, h, w), 0.1)
    tgt = jnp.broadcast_to(pixel_grid(h, w), (E, h, w, 2))
    wgt = jnp.full((E, h, w, 2), 0.5)
    solve = eqx.filter_jit(
        lambda P, d: ba.solve(ba.make_problem(P, d, pipe.rig.cam, pipe.rig.baseline, pipe.ii, pipe.jj, pipe.is_stereo, tgt, wgt,
                                              inv * 0 + 1e-3, n_fixed=1), max_steps=cfg.frontend.ba_steps + 1).cost  # fmt: skip
    )
    res["window_ba_ms"] = _time(solve, poses, inv, repeats=3)
    P2 = jaxlie.SE3(poses.wxyz_xyz[:2])
    mo = eqx.filter_jit(
        lambda P, d: ba.solve(ba.make_problem(P, d, pipe.rig.cam, pipe.rig.baseline, jnp.zeros(1, jnp.int32), jnp.ones(1, jnp.int32),
                                              jnp.zeros(1, bool), tgt[:1], wgt[:1], n_fixed=0, free=jnp.array([False, True]), min_invdepth=0.0),
                              motion_only=True, max_steps=cfg.frontend.track_ba_steps + 1).cost  # fmt: skip
    )
    res["tracking_ba_ms"] = _time(mo, P2, inv[:2])
    return res


@script
def main(argv: list[str] | None = None) -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--source", choices=["learned", "oracle"], default="learned")
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--frames", type=int, default=96, help="frames timed per method (after the compile chunk)")
    ap.add_argument("--rss-frames", type=int, nargs=2, default=[1000, 4000])
    ap.add_argument("--skip-rss", action="store_true")
    ap.add_argument("--skip-profile", action="store_true")
    ap.add_argument("--compile-only", action="store_true", help="only the compile-cache part (5)")
    ap.add_argument("--compile-seq", default=str(ROOT.parent / "shared" / "data" / "kitti_clip"))
    ap.add_argument("--rss-only", action="store_true", help="only the peak-RSS part (4), for either source")
    ap.add_argument("--real-only", action="store_true", help="only the real-sequence part (6)")
    ap.add_argument("--real-seq", default=str(ROOT.parent / "shared" / "data" / "kitti_clip"))
    ap.add_argument("--real-repeats", type=int, default=5)
    ap.add_argument("--real-compare", nargs="*", action="append", default=[], metavar="KEY=VALUE",
                    help="also run configs/mds.yaml with these overrides (e.g. frontend.active_keyframes=0); repeat the flag "
                         "for more variants (--flops and --profile take the first)")  # fmt: skip
    ap.add_argument("--flops", action="store_true", help="only the work count (8): XLA's FLOPs of a tracked frame and a keyframe")
    ap.add_argument("--profile", metavar="DIR", help="only the trace (7): a traced run of configs/mds.yaml on --real-seq, kept in DIR")
    ap.add_argument("--cache", default=os.path.join(tempfile.gettempdir(), "jaxloc-bench"))
    ap.add_argument("--rss-child", nargs=2, metavar=("SEQ", "SOURCE"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.rss_child:
        _rss_child(args.rss_child[0], args.rss_child[1], args.height, args.width)
        return
    if args.profile:  # before the backend starts: XLA reads its flags once
        dump = pathlib.Path(args.profile, "hlo").resolve()
        os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} --xla_dump_to={dump} --xla_dump_hlo_as_text".strip()

    import jax

    # the --real-compare variants (each flag's overrides); --flops and --profile take the first
    args.real_compare = [list(g) for g in args.real_compare if g]
    first = args.real_compare[0] if args.real_compare else []
    cache = pathlib.Path(args.cache)
    h, w = args.height, args.width
    report = {"device": jax.devices()[0].device_kind, "platform": platform.platform(), "jax": jax.__version__,
              "cpu_count": os.cpu_count(), "source": args.source, "resolution": [h, w]}  # fmt: skip
    if args.compile_only:
        for k in ("source", "resolution"):  # the shipped config's, not the arguments'
            report.pop(k)
        report.update(config="configs/mds.yaml", sequence=args.compile_seq)
        _compile(args, report)
        print(json.dumps(report))
        return
    if args.flops:
        for k in ("source", "resolution"):
            report.pop(k)
        report.update(config="configs/mds.yaml", sequence=args.real_seq, set=first)
        report["flops"] = _flops(args.real_seq, first)
        print(json.dumps(report))
        return
    if args.profile:
        for k in ("source", "resolution"):
            report.pop(k)
        report.update(config="configs/mds.yaml", sequence=args.real_seq, set=first)
        report["trace"] = _trace(args.real_seq, first, pathlib.Path(args.profile))
        print(json.dumps(report))
        return
    if args.real_only:
        for k in ("source", "resolution"):
            report.pop(k)
        report.update(config="configs/mds.yaml", sequence=args.real_seq, repeats=args.real_repeats)
        _real(args, report)
        print(json.dumps(report))
        return
    if not args.rss_only:
        seq_dir = _analytic_sequence(cache / f"analytic_{h}x{w}_{args.frames + 32}", args.frames + 32, h, w)
        _speed(args, seq_dir, report)
    if not args.skip_rss:
        _rss(args, cache, report)
    print(json.dumps(report))


def _speed(args, seq_dir: pathlib.Path, report: dict) -> None:
    """Parts 1-3: ms/frame of MDS and MDS+CGRP+H, the GRP+H overhead, the profile."""
    from jaxloc.slam import load_method_config, run_sequence
    from jaxloc.slam import open_for_method

    h, w = args.height, args.width
    times = {}
    for name in ("mds", "mds_cgrp_h"):
        cfg = load_method_config(ROOT / "configs" / f"{name}.yaml", [f"source={args.source}", f"height={h}", f"width={w}"])
        seq = open_for_method(seq_dir, cfg)
        r = run_sequence(seq, cfg)
        times[name] = r
        report[f"{name}_ms_per_frame"] = r.ms_per_frame
        report[f"{name}_compile_s"] = r.compile_s
        print(f"{cfg.name:12s} compile {r.compile_s:6.1f} s   {r.ms_per_frame:8.1f} ms/frame   "
              f"{1000.0 / r.ms_per_frame:6.2f} frames/s   keyframes {int(r.outputs['is_keyframe'].sum())}")  # fmt: skip
    mds_ms = report["mds_ms_per_frame"]
    report["frames_per_s"] = 1000.0 / mds_ms
    # End to end the two methods differ also in how many keyframes they take; the cost of
    # the GRP+H transitions themselves is timed in the same run by eval/bench_grp.py
    # (the step evaluates them on every frame, switched by array flags).
    diff = report["mds_cgrp_h_ms_per_frame"] - mds_ms
    report["end_to_end_difference_ms"] = diff
    cmd = [sys.executable, str(ROOT / "eval" / "bench_grp.py"), "--frames", "2000", "--mds-ms", f"{mds_ms:.6f}"]
    text = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    line = next(ln for ln in text.splitlines() if ln.startswith("GRP+H transitions:"))
    grp_ms = float(line.split(":")[1].split("ms")[0])
    report["grp_h_overhead_ms"] = grp_ms
    report["grp_h_overhead_pct"] = 100.0 * grp_ms / mds_ms
    print(f"GRP+H transitions {grp_ms:.3f} ms/frame = {report['grp_h_overhead_pct']:.2f} % of the MDS step "
          f"(end to end, with its own keyframe decisions, MDS+CGRP+H differs by {diff:+.1f} ms/frame)")
    if not args.skip_profile:
        cfg = load_method_config(ROOT / "configs" / "mds.yaml", [f"source={args.source}", f"height={h}", f"width={w}"])
        prof = _profile(cfg, open_for_method(seq_dir, cfg))
        print("profile (ms, each part compiled alone):")
        for k, v in prof.items():
            print(f"  {k:26s} {v:8.2f}")
        report["profile_ms"] = prof


def _compile(args, report: dict) -> None:
    """Part 5: compile time of a first and a second `jaxloc run` of the same config."""
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, JAXLOC_CACHE_DIR=os.path.join(tmp, "cache"))
        env.pop("JAX_COMPILATION_CACHE_DIR", None)
        for k in ("first", "second"):
            out = os.path.join(tmp, k)
            cmd = [sys.executable, "-m", "jaxloc", "run", args.compile_seq, "--config", str(ROOT / "configs" / "mds.yaml"),
                   "--no-progress", "--out", out]  # fmt: skip
            subprocess.run(cmd, check=True, env=env, capture_output=True)
            m = json.loads(pathlib.Path(out, "metrics.json").read_text())
            report[f"compile_s_{k}_run"] = m["compile_s"]
            report[f"ms_per_frame_{k}_run"] = m["ms_per_frame"]
            print(f"{k} run: compile {m['compile_s']:.1f} s, {m['ms_per_frame']:.1f} ms/frame, ATE {m['ate_m']:.4f} m")


def _flops(seq_path: str, overrides: list[str]) -> dict:
    """Part 8: the XLA cost analysis's FLOPs of the step's two halves (tracking a frame:
    ``decide``; a keyframe: ``keyframe_branch``) for configs/mds.yaml on the sequence's
    first frame, and of a frame at the sequence's keyframe fraction (from one run).
    Counted by the compiler, not timed: the figure does not move with the machine."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from jaxloc import slam
    from jaxloc.grp import empty_route

    cfg = slam.load_method_config(str(ROOT / "configs" / "mds.yaml"), overrides)
    seq = slam.open_for_method(seq_path, cfg)
    pipe = slam.make_pipeline(cfg, seq.rig)
    params = cfg.to_params()
    left, right = (jnp.asarray(x) for x in seq.frame(0))
    h8, w8 = cfg.height // 8, cfg.width // 8
    frame = slam.FrameData(left, right, jnp.zeros(()), jnp.asarray(True), jnp.zeros(7), jnp.zeros((h8, w8)))
    route = empty_route()
    state = slam.init_state(pipe, frame)

    def gflop(f, *args):
        dyn, static = eqx.partition(args, eqx.is_array)
        cost = jax.jit(lambda d: f(*eqx.combine(d, static))).lower(dyn).compile().cost_analysis()
        cost = cost[0] if isinstance(cost, list) else cost
        return float(cost["flops"]) / 1e9

    d = slam.decide(pipe, params, route, state, frame)
    tracked = gflop(slam.decide, pipe, params, route, state, frame)
    keyframe = gflop(slam.keyframe_branch, pipe, params, route, state, frame, d)
    kf = float(np.mean(slam.run_sequence(seq, cfg).outputs["is_keyframe"]))
    per_frame = tracked + kf * keyframe
    rate = matmul_gflops()
    print(f"{_label(overrides)}: tracking a frame {tracked:.3f} GFLOP, the keyframe branch {keyframe:.3f} GFLOP; "
          f"a frame at {kf:.2f} keyframes {per_frame:.2f} GFLOP")  # fmt: skip
    print(f"this machine's dense f32 matrix product: {rate:.1f} GFLOP/s; at that rate the step's FLOPs alone allow "
          f"{rate / per_frame:.2f} frames/s (10 frames/s needs {10 * per_frame:.0f} GFLOP/s)")  # fmt: skip
    return {"tracked_gflop": tracked, "keyframe_branch_gflop": keyframe, "keyframe_fraction": kf, "per_frame_gflop": per_frame,
            "matmul_gflop_per_s": rate, "frames_per_s_bound": rate / per_frame}  # fmt: skip


def matmul_gflops(n: int = 2048, repeats: int = 5) -> float:
    """The machine's dense f32 matrix-product rate (GFLOP/s) in XLA, all cores: the best
    of `repeats` products of two n × n matrices (2n³ FLOPs each). A convolution runs at
    most at this rate, so FLOPs per frame over it bound the frame rate from above."""
    import jax
    import jax.numpy as jnp

    a = jax.random.normal(jax.random.key(0), (n, n), jnp.float32)
    f = jax.jit(lambda x: x @ x)
    best_ms = min(_time(f, a, repeats=1) for _ in range(repeats))
    return 2.0 * n**3 / best_ms / 1e6


def _real(args, report: dict) -> None:
    """Part 6: the shipped config on a real sequence, K perturbed repeats, medians."""
    import csv

    names = ["compare"] + [f"compare_{k}" for k in range(2, len(args.real_compare) + 1)]
    variants = [("shipped", [])] + list(zip(names, args.real_compare))
    with tempfile.TemporaryDirectory() as tmp:
        for name, sets in variants:
            out = os.path.join(tmp, name)
            cmd = [sys.executable, "-m", "jaxloc", "eval", args.real_seq, "--configs", str(ROOT / "configs" / "mds.yaml"),
                   "--thresholds", "2.4", "--repeats", str(args.real_repeats), "--no-plots", "--no-progress", "--out", out]  # fmt: skip
            for kv in sets:
                cmd += ["--set", kv]
            subprocess.run(cmd, check=True, capture_output=True)
            with open(os.path.join(out, "results.csv"), newline="") as f:
                rows = list(csv.DictReader(f))
            ms = np.array([float(r["ms_per_frame"]) for r in rows])
            ate = np.array([float(r["ate_m"]) for r in rows])
            kf = np.array([float(r["keyframes"]) / float(r["frames"]) for r in rows])
            report[f"real_{name}"] = {"set": sets, "ms_per_frame": ms.tolist(), "ate_m": ate.tolist(),
                                      "median_ms_per_frame": float(np.median(ms)), "median_frames_per_s": float(1000.0 / np.median(ms)),
                                      "median_ate_m": float(np.median(ate)), "keyframe_fraction": float(np.median(kf))}  # fmt: skip
            print(f"{_label(sets)}: {np.median(ms):.1f} ms/frame ({ms.min():.1f}-{ms.max():.1f}), {1000.0 / np.median(ms):.2f} frames/s, "
                  f"ATE median {np.median(ate):.3f} m ({ate.min():.3f}-{ate.max():.3f}), keyframes {np.median(kf):.2f} of frames, "
                  f"{len(rows)} runs")  # fmt: skip
    for name, sets in variants:  # per frame, in this process: a keyframe against a tracked frame
        split = _frame_split(args.real_seq, sets)
        report[f"real_{name}"].update(split)
        print(f"{_label(sets)}: a keyframe {split['keyframe_ms']:.1f} ms, a tracked frame "
              f"{split['tracked_ms']:.1f} ms (medians over one run, the compile excluded)")
    a = report["real_shipped"]
    for name, sets in variants[1:]:
        b = report[f"real_{name}"]
        b["ate_change_pct"] = 100.0 * (b["median_ate_m"] / a["median_ate_m"] - 1.0)
        print(f"{_label(sets)} against the shipped config: ATE {b['ate_change_pct']:+.1f} %, "
              f"{a['median_ms_per_frame'] / b['median_ms_per_frame']:.2f}x the frame rate")


def _label(sets: list[str]) -> str:
    return " ".join(sets) or "configs/mds.yaml"


def _frame_split(seq_dir: str, sets: list[str]) -> dict:
    """Median wall time of a keyframe and of a tracked frame (the loop driver hands each
    frame out when it is done; the first run compiles, the second is timed)."""
    from jaxloc.compile_cache import enable_compile_cache
    from jaxloc.slam import load_method_config, open_for_method, run_sequence

    enable_compile_cache()
    cfg = load_method_config(ROOT / "configs" / "mds.yaml", sets)
    for _ in range(2):
        stamps, kf = [], []

        def on_chunk(t, o):
            stamps.append(time.perf_counter())
            kf.extend(np.asarray(o["is_keyframe"]).reshape(-1).tolist())

        run_sequence(open_for_method(seq_dir, cfg), cfg, on_chunk=on_chunk)
    dt = np.diff(np.array(stamps)) * 1000.0
    is_kf = np.array(kf[1:], bool)
    return {"keyframe_ms": float(np.median(dt[is_kf])), "tracked_ms": float(np.median(dt[~is_kf]))}


# Kinds of XLA:CPU thunks, by the instruction names the compiler gives them; the first
# pattern that matches wins. YNNPACK/XNNPACK/oneDNN fusions hold the convolutions here.
_WAITING, _HOST = "waiting (executor threads)", "host (Python, runtime)"
_KINDS = (
    (_WAITING, r"\(wait for completion\)|Await"),
    (_HOST, r"^\$"),
    ("convolutions", r"^(ynn_fusion|xnn_fusion|onednn|convolution)"),
    ("matrix products", r"^dot"),
    ("gathers and scatters", r"gather|scatter|dynamic-slice|dynamic-update-slice|dynamic_slice|dynamic_update_slice"),
    ("layout copies", r"transpose|^copy"),
    ("other fused loops and thunks", r""),
)


def thunk_self_times(events) -> dict[str, int]:
    """Self time (ns) per key of one thread's events ``(key, start_ns, duration_ns)``:
    an event's duration less that of the events nested in it."""
    self_t: dict[str, int] = {}
    stack: list[tuple[int, int, str]] = []
    for name, s, d in sorted(events, key=lambda e: (e[1], -e[2])):
        while stack and stack[-1][0] + stack[-1][1] <= s:
            stack.pop()
        if stack:
            self_t[stack[-1][2]] -= d
        self_t[name] = self_t.get(name, 0) + d
        stack.append((s, d, name))
    return self_t


def thunk_kind(name: str) -> str:
    import re

    return next(k for k, pat in _KINDS if re.search(pat, name))


# The step's named scopes (jaxloc/slam/_step.py): where a frame is, and what it runs.
_STAGES = ("encoder", "tracking", "keyframe")
_PARTS = ("correlation", "update", "ba")


def scope_part(op_name: str) -> str:
    """``"tracking/update"``, ``"keyframe/ba"``, ``"encoder"``, ... from an HLO op_name
    path (``jit(f)/while/body/keyframe/update/conv_general_dilated``); ``"other"``."""
    names = op_name.split("/")
    stage = next((n for n in names if n in _STAGES), None)
    part = next((n for n in names if n in _PARTS), None)
    if stage is None:
        return "other"
    return stage if stage == "encoder" or part is None else f"{stage}/{part}"


def hlo_parts(dump: pathlib.Path) -> dict[tuple[str, str], str]:
    """``(module, instruction)`` → :func:`scope_part` over the optimised HLO modules XLA
    dumped (``--xla_dump_to``, files ``module_NNNN.<module>.cpu_after_optimizations.txt``).

    An instruction's part is that of its own ``op_name``. XLA drops the metadata of
    some fusions and of the instructions inside them (in the shipped step, the update
    operator's gate convolutions: 24 % of a frame's XLA work read "other"); such an
    instruction takes the part its fused computation's instructions name most often,
    else that of its first operand that has one (a fusion inherits the part of the
    values it consumes), repeated until nothing changes."""
    import collections
    import re

    head = re.compile(r"^(?:ENTRY )?%?([\w.\-]+) \(")
    inst = re.compile(r"\s*(?:ROOT )?%?([\w.\-]+) = (.*)$")
    op_name = re.compile(r'op_name="([^"]*)"')
    callee = re.compile(r"calls=%?([\w.\-]+)")
    arguments = re.compile(r"[^(]*\(([^)]*)\)")
    parts: dict[tuple[str, str], str] = {}
    for f in dump.glob("module_*.cpu_after_optimizations.txt"):
        module = f.name.split(".", 1)[1].removesuffix(".cpu_after_optimizations.txt")
        own: dict[str, str] = {}  # instruction -> part, from its own op_name
        inner: dict[str, collections.Counter] = {}  # computation -> parts of its instructions
        calls: dict[str, str] = {}  # instruction -> the computation it calls
        operands: dict[str, list[str]] = {}
        comp = None
        for line in f.read_text().splitlines():
            h = head.match(line)
            if h and line.rstrip().endswith("{"):
                comp = h.group(1)
                inner.setdefault(comp, collections.Counter())
                continue
            m = inst.match(line)
            if not m:
                continue
            name, rhs = m.groups()
            n = op_name.search(rhs)
            if n:
                own[name] = scope_part(n.group(1))
                if comp is not None:
                    inner[comp][own[name]] += 1
            c = callee.search(rhs)
            if c:
                calls[name] = c.group(1)
            args = arguments.match(rhs)
            operands[name] = re.findall(r"%([\w.\-]+)", args.group(1)) if args else []
        resolved = dict(own)
        for name, comp_name in calls.items():
            if name not in resolved and inner.get(comp_name):
                resolved[name] = inner[comp_name].most_common(1)[0][0]
        changed = True
        while changed:
            changed = False
            for name, ops in operands.items():
                if name not in resolved:
                    got = next((resolved[o] for o in ops if o in resolved), None)
                    if got is not None:
                        resolved[name], changed = got, True
        parts.update({(module, k): v for k, v in resolved.items()})
    return parts


def trace_self_times(xplane: pathlib.Path) -> dict[tuple[str, str, bool], int]:
    """Self time (ns) of every ``(module, event name, is an XLA thunk)`` over the CPU
    threads of a ``jax.profiler`` trace file. A thunk is an event with an ``hlo_op``
    stat; small ones run on the calling thread."""
    import jax

    data = jax.profiler.ProfileData.from_file(str(xplane))
    total: dict[tuple[str, str, bool], int] = {}
    for plane in data.planes:
        if plane.name != "/host:CPU":
            continue
        for line in plane.lines:
            evs = []
            for e in line.events:
                if e.name.startswith(("ThreadpoolListener", "end: ")) or e.name == "ThunkExecutor::Execute":
                    continue
                st = dict(e.stats)
                evs.append(((st.get("hlo_module", ""), e.name, "hlo_op" in st), e.start_ns, e.duration_ns))
            for key, ns in thunk_self_times(evs).items():
                total[key] = total.get(key, 0) + ns
    return total


def kind_times(self_times: dict[tuple[str, str, bool], int], parts: dict[tuple[str, str], str] | None = None) -> dict[str, float]:
    """:func:`trace_self_times` summed (ms) by kind: an XLA thunk by :func:`thunk_kind`,
    or with `parts` (:func:`hlo_parts`) by the step's part; any other event is the
    executor's waiting or the host's time."""
    kinds: dict[str, float] = {}
    for (module, name, thunk), ns in self_times.items():
        if not thunk:
            kind = _WAITING if thunk_kind(name) == _WAITING else _HOST
        elif parts is not None:
            kind = parts.get((module, name), "other")
        else:
            kind = thunk_kind(name)
        kinds[kind] = kinds.get(kind, 0.0) + ns / 1e6
    return kinds


def _trace(seq_dir: str, sets: list[str], out: pathlib.Path) -> dict:
    """Part 7: a traced second run (the first compiles), self times by kind, ms/frame."""
    import jax

    from jaxloc.slam import load_method_config, open_for_method, run_sequence

    # no persistent cache here: the first run compiles, so XLA dumps the optimised
    # programs that name each thunk's part (main() set --xla_dump_to)
    cfg = load_method_config(ROOT / "configs" / "mds.yaml", sets)
    run_sequence(open_for_method(seq_dir, cfg), cfg)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with jax.profiler.trace(str(out)):
        r = run_sequence(open_for_method(seq_dir, cfg), cfg)
    wall = time.perf_counter() - t0
    pb = max(out.rglob("*.xplane.pb"), key=lambda p: p.stat().st_mtime)
    self_times = trace_self_times(pb)
    kinds = {k: 0.0 for k, _ in _KINDS} | kind_times(self_times)
    by_part = kind_times(self_times, hlo_parts(out / "hlo"))
    n = len(r.outputs["is_keyframe"])
    busy = sum(v for k, v in kinds.items() if k not in (_WAITING, _HOST))
    print(f"trace of {n} frames ({int(r.outputs['is_keyframe'].sum())} keyframes) in {out}: {1000.0 * wall / n:.1f} ms/frame traced, "
          f"{r.ms_per_frame:.1f} as the run reports it; self time per frame, summed over threads:")  # fmt: skip
    for k, v in kinds.items():
        share = f"{100.0 * v / busy:5.1f} % of the XLA work" if k not in (_WAITING, _HOST) else ""
        print(f"  {k:30s} {v / n:8.1f} ms  {share}")
    print("the XLA work by the step's part (its named scopes), per frame:")
    for k, v in sorted(by_part.items(), key=lambda kv: -kv[1]):
        if k not in (_WAITING, _HOST):
            print(f"  {k:30s} {v / n:8.1f} ms  {100.0 * v / busy:5.1f} %")
    return {"frames": n, "traced_ms_per_frame": 1000.0 * wall / n, "self_ms_per_frame": {k: v / n for k, v in kinds.items()},
            "part_ms_per_frame": {k: v / n for k, v in by_part.items()}}  # fmt: skip


def _rss(args, cache: pathlib.Path, report: dict) -> None:
    """Part 4: peak RSS over two sequence lengths, each in a fresh subprocess."""
    h, w = args.height, args.width
    rss = {}
    for n in args.rss_frames:
        d = _analytic_sequence(cache / f"analytic_{h}x{w}_{n}", n, h, w)
        cmd = [sys.executable, __file__, "--rss-child", str(d), args.source, "--height", str(h), "--width", str(w)]
        out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.strip().splitlines()[-1]
        rss[n] = json.loads(out)
        print(f"{n} frames: peak RSS {rss[n]['peak_rss_mb']:.0f} MB, {rss[n]['ms_per_frame']:.1f} ms/frame")
    a, b = args.rss_frames
    report["peak_rss_mb"] = {str(k): v["peak_rss_mb"] for k, v in rss.items()}
    report["rss_ratio"] = rss[b]["peak_rss_mb"] / rss[a]["peak_rss_mb"]
    print(f"RSS ratio {b}/{a} frames: {report['rss_ratio']:.3f} (must be <= 1.05)")


if __name__ == "__main__":
    sys.exit(main())
