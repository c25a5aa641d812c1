"""Benchmark of the synthetic-city stereo renderer: compile time and stereo frames/s.

    .venv/bin/python eval/bench_render.py [--height 192 --width 640 --batch 8 --batches 4] [--profile DIR]

Prints the device, versions, the compile time (first call) separately from the steady
state, wall-clock frames/s and process CPU-seconds per frame (on a shared machine the
CPU time is the stable figure: frames/s on N idle cores ≈ N / cpu_s_per_frame when XLA
keeps the cores busy). ``--profile DIR`` also records the timed calls with the JAX
profiler (a Perfetto trace in DIR) and prints the XLA ops that took the most time.
"""

from __future__ import annotations

import collections
import contextlib
import glob
import gzip
import json
import os
import platform
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxloc import synth
from jaxloc.cli import Parser, script


@script
def main(argv: list[str] | None = None) -> None:
    ap = Parser(description=__doc__.splitlines()[0])
    ap.add_argument("--height", type=int, default=192)
    ap.add_argument("--width", type=int, default=640)
    ap.add_argument("--batch", type=int, default=8, help="frames per jit call")
    ap.add_argument("--batches", type=int, default=4, help="timed calls after the compile")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--n-boxes", type=int, default=64)
    ap.add_argument("--profile", metavar="DIR", help="trace the timed calls into DIR and print the top XLA ops")
    ap.add_argument("--top", type=int, default=15, help="ops listed with --profile")
    args = ap.parse_args(argv)

    cfg = synth.SynthConfig(camera=synth.CameraConfig(height=args.height, width=args.width))
    t0 = time.perf_counter()
    sd = synth.prepare_drive(cfg, args.batch * (args.batches + 1) * 4, args.seed)
    t_city = time.perf_counter() - t0
    h = cfg.camera.mount_height_m
    boxes = sd.traffic.boxes()

    def call(k):
        idx = np.arange(k * args.batch, (k + 1) * args.batch) * 4  # every 4th frame: varied views
        dyn = synth.DynamicBoxes.from_numpy([boxes[i] for i in idx], synth.MAX_VEHICLES)
        out = synth.render_stereo(sd.scene, sd.rig, jnp.asarray(sd.drive.xy[idx]), jnp.asarray(sd.drive.yaw[idx]), h, dyn, sd.light,
                                  n_boxes=args.n_boxes)
        return jax.block_until_ready(out)

    t0 = time.perf_counter()
    call(0)
    t_compile = time.perf_counter() - t0
    trace = jax.profiler.trace(args.profile, create_perfetto_trace=True) if args.profile else contextlib.nullcontext()
    with trace:
        w0, c0 = time.perf_counter(), time.process_time()
        for k in range(1, args.batches + 1):
            call(k)
        wall, cpu = time.perf_counter() - w0, time.process_time() - c0
    n = args.batch * args.batches
    print(f"device: {jax.devices()[0].device_kind} ({jax.default_backend()}), {os.cpu_count()} CPU cores, "
          f"load average {os.getloadavg()[0]:.1f}; jax {jax.__version__}, python {platform.python_version()}")
    print(f"city + drive + scene upload: {t_city:.2f} s ({len(sd.city.boxes)} boxes, {len(sd.city.edges)} roads)")
    print(f"resolution {args.height}x{args.width} stereo, batch {args.batch}, n_boxes {args.n_boxes}")
    print(f"compile (first call): {t_compile:.2f} s")
    print(f"steady state: {n / wall:.2f} stereo frames/s wall, {1000 * wall / n:.1f} ms/frame; "
          f"{cpu / n:.3f} CPU-s/frame (≈ {os.cpu_count() / (cpu / n):.1f} frames/s on {os.cpu_count()} idle cores)")
    if args.profile:
        _print_top_ops(args.profile, n, args.top)


def _print_top_ops(trace_dir: str, n_frames: int, top: int) -> None:
    """Aggregate the trace's XLA op events (fusions, sorts, gathers; not the loops and
    conditionals that contain them) by name: ms per frame, summed over threads."""
    files = sorted(glob.glob(os.path.join(trace_dir, "**", "*.trace.json.gz"), recursive=True), key=os.path.getmtime)
    if not files:
        print(f"no trace found under {trace_dir}")
        return
    events = json.load(gzip.open(files[-1]))
    events = events["traceEvents"] if isinstance(events, dict) else events
    total: collections.Counter = collections.Counter()
    for e in events:
        name = e.get("name", "")
        if e.get("ph") != "X" or name.startswith(("$", "Thunk", "while", "cond", "call")) or " " in name:
            continue
        total[name] += e.get("dur", 0.0)
    print(f"XLA ops, ms per frame (trace in {files[-1]}):")
    for name, us in total.most_common(top):
        print(f"  {us / 1000 / n_frames:7.2f}  {name}")
    print(f"  {sum(total.values()) / 1000 / n_frames:7.2f}  (all {len(total)} ops)")


if __name__ == "__main__":
    sys.exit(main())
