"""Benchmark: can the next frame's encoder run beside the current keyframe's update?

Times, at 96×320 with the shipped weights, the stereo encoder alone, one update
iteration over the 7 edges a keyframe updates (`frontend.active_keyframes: 1`), and both
dispatched together (JAX dispatches asynchronously; XLA:CPU may run two executables at
once). If "together" is well below the sum, overlapping them in the host loop pays.

    .venv/bin/python eval/bench_overlap.py
"""

import time, jax, jax.numpy as jnp
from jaxloc import net
model, _ = net.load_default()
enc = jax.jit(lambda m, x: m.encode_features(x))
conv = jax.jit(lambda m, p, n, i, c0, c1: m.update_step(p, n, i, c0, c1))
imgs = jnp.ones((2, 96, 320)) * 0.5
f = enc(model, imgs); f.block_until_ready()
E=7
fm = jnp.broadcast_to(f[0], (E,)+f[0].shape)
pyr = jax.jit(lambda m,a,b: m.corr_pyramid(a,b))(model, fm, fm)
netc, inp = model.encode_context(imgs[:1])
n = jnp.broadcast_to(netc[0], (E,)+netc[0].shape); i_ = jnp.broadcast_to(inp[0], (E,)+inp[0].shape)
from jaxloc.geometry import pixel_grid
c0 = pixel_grid(12, 40); c1 = jnp.broadcast_to(c0, (E,12,40,2))
out = conv(model, pyr, n, i_, c0, c1); jax.block_until_ready(out)
def t(fn, k=20):
    t0=time.perf_counter()
    for _ in range(k): fn()
    return (time.perf_counter()-t0)/k*1000
a = t(lambda: enc(model, imgs).block_until_ready())
b = t(lambda: jax.block_until_ready(conv(model, pyr, n, i_, c0, c1)))
def both():
    o1 = conv(model, pyr, n, i_, c0, c1); o2 = enc(model, imgs); jax.block_until_ready((o1, o2))
c = t(both)
print(f"encoder {a:.1f} ms, update(7 edges) {b:.1f} ms, both dispatched together {c:.1f} ms (sum {a+b:.1f})")
