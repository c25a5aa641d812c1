"""Trajectory metrics: Umeyama alignment, ATE (3-D and ground-plane 2-D), RPE; equal to evo's.

Host-side NumPy float64 (metrics run once per sequence, outside the scan), except
:func:`umeyama_sim3`, a jittable JAX version for use inside the pipeline.
"""

from jaxloc.metrics._align import (
    ALIGN_KINDS as ALIGN_KINDS,
    MIN_POSES_FOR_ALIGNMENT as MIN_POSES_FOR_ALIGNMENT,
    align_trajectory as align_trajectory,
    paired as paired,
)
from jaxloc.metrics._ate import DOWN_AXIS as DOWN_AXIS, AteResult as AteResult, ate as ate
from jaxloc.metrics._rpe import RpeResult as RpeResult, pose_pairs as pose_pairs, rpe as rpe
from jaxloc.metrics._stats import error_stats as error_stats
from jaxloc.metrics._umeyama import (
    Alignment as Alignment,
    DegenerateAlignmentError as DegenerateAlignmentError,
    umeyama as umeyama,
    umeyama_sim3 as umeyama_sim3,
)
