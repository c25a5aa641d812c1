"""Stereo sequences and dataset loaders (KITTI layout = jaxloc's format, RobotCar, EuRoC).

`open_sequence(path, **options)` detects the layout and returns a lazily read
:class:`StereoSequence`; `SequenceWriter` / `write_sequence_dir` write jaxloc's format.
"""

from jaxloc.data._common import SequenceWarning as SequenceWarning
from jaxloc.data._detect import FORMATS as FORMATS, detect_format as detect_format, open_sequence as open_sequence
from jaxloc.data._sequence import (
    FrameChunk as FrameChunk,
    SequenceSource as SequenceSource,
    StereoSequence as StereoSequence,
)
