"""Geometry: SE3/Sim3, pinhole + stereo rig, projective ops, ground-plane quantities."""

from jaxloc.geometry._camera import Pinhole as Pinhole, StereoRig as StereoRig
from jaxloc.geometry._ground import (
    ground_forward as ground_forward,
    ground_heading as ground_heading,
    ground_right as ground_right,
    ground_xy as ground_xy,
    menger_curvature as menger_curvature,
    wrap_angle as wrap_angle,
)
from jaxloc.geometry._lie import (
    SE3 as SE3,
    SO3 as SO3,
    Sim3 as Sim3,
    se3_from_matrix as se3_from_matrix,
    se3_interpolate as se3_interpolate,
    se3_to_matrix as se3_to_matrix,
)
from jaxloc.geometry._projective import (
    MIN_DEPTH as MIN_DEPTH,
    backproject as backproject,
    backproject_points as backproject_points,
    induced_flow as induced_flow,
    pixel_grid as pixel_grid,
    project as project,
    reproject as reproject,
    transform_homogeneous as transform_homogeneous,
)
