"""Summary statistics of per-pose errors, with evo's names and definitions."""

from __future__ import annotations

import dataclasses

import numpy as np

__all__ = ["error_stats", "ErrorStats", "STAT_NAMES"]

STAT_NAMES = ("rmse", "mean", "median", "std", "min", "max", "sse")


@dataclasses.dataclass(frozen=True, eq=False, kw_only=True)
class ErrorStats:
    """The statistics fields shared by ATE and RPE results (keyword-only, so subclasses
    keep their own positional fields first); subclasses define ``errors``."""

    rmse: float
    mean: float
    median: float
    std: float
    min: float
    max: float
    sse: float

    @property
    def n(self) -> int:
        return int(self.errors.shape[0])

    def stats(self) -> dict[str, float]:
        return {k: getattr(self, k) for k in STAT_NAMES}


def error_stats(errors: np.ndarray) -> dict[str, float]:
    """``rmse, mean, median, std, min, max, sse`` of (M,) errors (``std`` is the population std, as evo)."""
    e = np.asarray(errors, np.float64)
    if e.size == 0:
        nan = float("nan")
        return dict(rmse=nan, mean=nan, median=nan, std=nan, min=nan, max=nan, sse=0.0)
    sse = float(np.dot(e, e))
    return dict(
        rmse=float(np.sqrt(sse / e.size)),
        mean=float(np.mean(e)),
        median=float(np.median(e)),
        std=float(np.std(e)),
        min=float(np.min(e)),
        max=float(np.max(e)),
        sse=sse,
    )
