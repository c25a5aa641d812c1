"""Shared by the weather and blur-index tests: one jitted `corrupt_stereo` (a single
compilation for every preset, since the config is a pytree) and test images at the
working resolution 192×640."""

from __future__ import annotations

import pathlib

import cv2
import jax
import jax.numpy as jnp
import numpy as np

from jaxloc import image as im

H, W = 192, 640

corrupt_jit = jax.jit(im.corrupt_stereo)


def kitti_pairs_192x640(shared: pathlib.Path, frames) -> list[tuple[jax.Array, jax.Array]]:
    out = []
    for k in frames:
        pair = []
        for cam in (0, 1):
            img = cv2.imread(str(shared / "kitti_clip" / f"image_{cam}" / f"{k:06d}.png"), cv2.IMREAD_GRAYSCALE)
            img = cv2.resize(img.astype(np.float32) / 255.0, (W, H), interpolation=cv2.INTER_AREA)
            pair.append(jnp.asarray(img))
        out.append(tuple(pair))
    return out


def synthetic_scene(seed: int = 0) -> np.ndarray:
    """(192, 640) float32 in [0, 1]: sky, a textured road, blocks with sharp edges."""
    rng = np.random.default_rng(seed)
    img = np.zeros((H, W), np.float32)
    img[: H // 3] = 0.85  # sky
    v = np.arange(H)[:, None]
    img[H // 3 :] = 0.35 + 0.1 * np.sin(np.arange(W)[None] / 7.0) * (v[H // 3 :] / H)
    for _ in range(12):
        u0, w = rng.integers(0, W - 40), rng.integers(15, 60)
        top = rng.integers(H // 6, H // 2)
        img[top : H // 2 + 10, u0 : u0 + w] = rng.uniform(0.1, 0.7)
    noise = cv2.GaussianBlur(rng.uniform(-0.1, 0.1, (H, W)).astype(np.float32), (0, 0), 1.0)
    return np.clip(img + noise, 0.0, 1.0).astype(np.float32)
