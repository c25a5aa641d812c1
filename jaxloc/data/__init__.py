"""Stereo sequences and dataset loaders (KITTI layout = jaxloc's format, RobotCar, EuRoC,
ROS 1 / ROS 2 bags).

`open_sequence(path, **options)` detects the layout and returns a lazily read
:class:`StereoSequence`; `SequenceWriter` / `write_sequence_dir` write jaxloc's format.
"""

from jaxloc.data._calib import StereoCalibration as StereoCalibration, read_stereo_calibration as read_stereo_calibration
from jaxloc.data._common import SequenceWarning as SequenceWarning
from jaxloc.data._detect import (
    FORMATS as FORMATS,
    detect_format as detect_format,
    open_sequence as open_sequence,
    sequence_ground_truth as sequence_ground_truth,
)
from jaxloc.data._sequence import (
    FrameChunk as FrameChunk,
    SequenceSource as SequenceSource,
    StereoSequence as StereoSequence,
)
from jaxloc.data._trajectory import (
    Trajectory as Trajectory,
    associate as associate,
    associate_trajectories as associate_trajectories,
    read_euroc_gt as read_euroc_gt,
    read_kitti_poses as read_kitti_poses,
    read_times as read_times,
    read_trajectory as read_trajectory,
    read_tum as read_tum,
    write_kitti_poses as write_kitti_poses,
    write_times as write_times,
    write_tum as write_tum,
)
from jaxloc.data._writer import SequenceWriter as SequenceWriter, write_sequence_dir as write_sequence_dir
