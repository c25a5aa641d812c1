"""Pinhole camera and rectified stereo rig.

Pixel convention: integer coordinates are pixel centres, so resizing an image by a
factor ``s`` maps ``u -> (u + 0.5) s - 0.5``. This is the convention of OpenCV's
INTER_AREA / average pooling, and of a stride-8 feature map whose cell ``k`` covers
image pixels ``8k .. 8k+7``.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
from jaxtyping import Array, Float

__all__ = ["Pinhole", "StereoRig"]


class Pinhole(eqx.Module):
    """Pinhole intrinsics (pixels). Fields may carry batch axes."""

    fx: Float[Array, "*batch"]
    fy: Float[Array, "*batch"]
    cx: Float[Array, "*batch"]
    cy: Float[Array, "*batch"]

    def __init__(self, fx, fy, cx, cy):
        self.fx = jnp.asarray(fx, dtype=jnp.result_type(float))
        self.fy = jnp.asarray(fy, dtype=jnp.result_type(float))
        self.cx = jnp.asarray(cx, dtype=jnp.result_type(float))
        self.cy = jnp.asarray(cy, dtype=jnp.result_type(float))

    def scaled(self, sx, sy) -> "Pinhole":
        """Intrinsics of the image resized by factors ``sx`` (width) and ``sy`` (height)."""
        return Pinhole(self.fx * sx, self.fy * sy, (self.cx + 0.5) * sx - 0.5, (self.cy + 0.5) * sy - 0.5)

    def as_matrix(self) -> Float[Array, "*batch 3 3"]:
        z = jnp.zeros_like(self.fx)
        o = jnp.ones_like(self.fx)
        return jnp.stack(
            [jnp.stack([self.fx, z, self.cx], -1), jnp.stack([z, self.fy, self.cy], -1), jnp.stack([z, z, o], -1)], -2
        )


class StereoRig(eqx.Module):
    """A rectified stereo pair: identical intrinsics, right camera at +baseline along x.

    A point ``p`` in the left camera frame is at ``p - (baseline, 0, 0)`` in the right
    camera frame; its disparity is ``fx · baseline / z`` pixels (left u minus right u).

    **Fields:**

    - `cam`: intrinsics of both rectified cameras at resolution (`height`, `width`).
    - `baseline`: metres, > 0.
    - `height`, `width`: image size in pixels (static).
    """

    cam: Pinhole
    baseline: Float[Array, ""]
    height: int = eqx.field(static=True)
    width: int = eqx.field(static=True)

    def __init__(self, cam: Pinhole, baseline, height: int, width: int):
        self.cam = cam
        self.baseline = jnp.asarray(baseline, dtype=jnp.result_type(float))
        self.height = int(height)
        self.width = int(width)

    def resized(self, height: int, width: int) -> "StereoRig":
        """The rig for images resized to (``height``, ``width``)."""
        return StereoRig(self.cam.scaled(width / self.width, height / self.height), self.baseline, height, width)

    def downsampled(self, factor: int) -> "StereoRig":
        """The rig of a stride-``factor`` feature map (size must divide evenly)."""
        if self.height % factor or self.width % factor:
            raise ValueError(f"image size {self.height}x{self.width} is not divisible by {factor}")
        return self.resized(self.height // factor, self.width // factor)

    def T_right_left(self):
        """SE3 taking left-camera coordinates to right-camera coordinates."""
        from jaxloc.geometry._lie import SE3, SO3

        t = jnp.stack([-self.baseline, jnp.zeros_like(self.baseline), jnp.zeros_like(self.baseline)])
        return SE3.from_rotation_and_translation(SO3(jnp.array([1.0, 0.0, 0.0, 0.0], t.dtype)), t)

    def disparity(self, depth: Float[Array, "*shape"]) -> Float[Array, "*shape"]:
        """Disparity in pixels for metric depth."""
        return self.cam.fx * self.baseline / depth
