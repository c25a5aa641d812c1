"""Umeyama's closed-form least-squares similarity between two point sets.

S. Umeyama, "Least-squares estimation of transformation parameters between two point
patterns", IEEE PAMI 13(4), 1991. Given paired points ``x_i`` (source, e.g. the estimate)
and ``y_i`` (destination, e.g. ground truth) it finds ``s, R, t`` minimising
``Σ_i w_i ‖y_i − (s R x_i + t)‖²`` (eq. 1); ``s = 1`` gives the rigid (Kabsch) solution.

Two versions: :func:`umeyama` (NumPy float64, any dimension, for metrics) and
:func:`umeyama_sim3` (JAX, jittable and differentiable, returns a :class:`Sim3`).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import jaxlie
import numpy as np
from jaxtyping import ArrayLike, Float

from jaxloc.geometry import Sim3

__all__ = ["Alignment", "DegenerateAlignmentError", "umeyama", "umeyama_sim3"]


class DegenerateAlignmentError(ValueError):
    """The points do not fix a unique alignment (too few, or all on a line / a point)."""


@dataclasses.dataclass(frozen=True, eq=False)
class Alignment:
    """A similarity ``x_dst = s · R x_src + t`` found by alignment (float64, host side).

    **Fields:**

    - `scale`: ``s`` (1 for a rigid or no alignment).
    - `rotation`: (d, d) ``R``, a proper rotation.
    - `translation`: (d,) ``t``, in the destination frame's unit (metres for GT).
    - `kind`: ``"sim3"``, ``"se3"`` or ``"none"``.
    """

    scale: float
    rotation: np.ndarray
    translation: np.ndarray
    kind: str = "sim3"

    @staticmethod
    def identity(dim: int = 3) -> "Alignment":
        return Alignment(1.0, np.eye(dim), np.zeros(dim), "none")

    def apply(self, x: Float[ArrayLike, "*batch d"]) -> np.ndarray:
        """Map source points (…, d) into the destination frame."""
        return self.scale * np.asarray(x, np.float64) @ self.rotation.T + self.translation

    def as_matrix(self) -> np.ndarray:
        """(d+1, d+1) ``[[s R, t], [0, 1]]``."""
        d = self.rotation.shape[0]
        M = np.eye(d + 1)
        M[:d, :d] = self.scale * self.rotation
        M[:d, d] = self.translation
        return M

    def as_sim3(self) -> Sim3:
        """The 3-D alignment as a :class:`jaxloc.geometry.Sim3` (dtype follows JAX's x64 flag)."""
        if self.rotation.shape != (3, 3):
            raise ValueError("as_sim3 needs a 3-D alignment")
        return Sim3(
            jaxlie.SO3.from_matrix(jnp.asarray(self.rotation)),
            jnp.asarray(self.translation),
            jnp.log(jnp.asarray(self.scale)),
        )


def umeyama(
    x_src: Float[ArrayLike, "N d"],
    y_dst: Float[ArrayLike, "N d"],
    with_scale: bool = True,
) -> tuple[float, np.ndarray, np.ndarray]:
    """Least-squares ``(s, R, t)`` with ``y ≈ s R x + t`` (NumPy float64, Umeyama 1991).

    Raises :class:`DegenerateAlignmentError` for fewer than 2 points or a covariance of
    rank below ``d − 1`` (e.g. all points on one line in 3-D), where R is not unique.
    """
    x = np.asarray(x_src, np.float64)
    y = np.asarray(y_dst, np.float64)
    if x.shape != y.shape or x.ndim != 2:
        raise ValueError(f"umeyama: expected two (N, d) arrays of one shape, got {x.shape} and {y.shape}")
    n, d = x.shape
    if n < 2:
        raise DegenerateAlignmentError(f"{n} point(s) cannot fix an alignment")
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    var_x = np.sum(xc * xc) / n  # eq. 36
    cov = yc.T @ xc / n  # eq. 38, Σ_xy = 1/n Σ (y − μy)(x − μx)ᵀ
    U, D, Vt = np.linalg.svd(cov)
    if np.count_nonzero(D > np.finfo(np.float64).eps * max(1.0, D[0])) < d - 1:
        raise DegenerateAlignmentError("points are degenerate (collinear or coincident): rotation not unique")
    S = np.ones(d)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:  # eq. 43: keep R a rotation, not a reflection
        S[-1] = -1.0
    R = (U * S) @ Vt  # eq. 40
    s = float(np.sum(D * S) / var_x) if with_scale else 1.0  # eq. 42
    t = my - s * R @ mx  # eq. 41
    return s, R, t


def umeyama_sim3(
    p_src: Float[ArrayLike, "N 3"],
    p_dst: Float[ArrayLike, "N 3"],
    weights: Float[ArrayLike, " N"] | None = None,
    with_scale: bool = True,
) -> Sim3:
    """JAX Umeyama: the :class:`Sim3` ``T`` minimising ``Σ w_i ‖p_dst_i − T(p_src_i)‖²``.

    Jittable and differentiable (away from degenerate configurations, where the SVD's
    gradient is undefined); ``weights`` (N,) ≥ 0 default to ones, e.g. a validity mask.
    ``with_scale=False`` gives the rigid solution (log-scale 0). Degenerate inputs give
    a non-unique rotation rather than an error (this runs under jit).
    """
    x = jnp.asarray(p_src)
    y = jnp.asarray(p_dst)
    w = jnp.ones(x.shape[0], x.dtype) if weights is None else jnp.asarray(weights, x.dtype)
    w_sum = jnp.sum(w)
    mx = jnp.sum(w[:, None] * x, axis=0) / w_sum
    my = jnp.sum(w[:, None] * y, axis=0) / w_sum
    xc, yc = x - mx, y - my
    var_x = jnp.sum(w * jnp.sum(xc * xc, axis=-1)) / w_sum
    cov = (w[:, None] * yc).T @ xc / w_sum
    U, D, Vt = jnp.linalg.svd(cov)
    sign = jnp.sign(jnp.linalg.det(U) * jnp.linalg.det(Vt))
    S = jnp.array([1.0, 1.0, 0.0], x.dtype) + jnp.array([0.0, 0.0, 1.0], x.dtype) * jnp.where(sign < 0, -1.0, 1.0)
    R = (U * S) @ Vt
    log_s = jnp.log(jnp.sum(D * S) / var_x) if with_scale else jnp.zeros((), x.dtype)
    t = my - jnp.exp(log_s) * R @ mx
    return Sim3(jaxlie.SO3.from_matrix(R), t, log_s)
