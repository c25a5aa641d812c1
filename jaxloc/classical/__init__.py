"""Classical dense correspondences (OpenCV SGBM stereo and DIS optical flow) on the 1/8 grid.

The CPU correspondence source of the VO (``source: classical``) and the teacher of the
network's training on real, unlabeled video::

    disp, ok = jaxloc.classical.stereo_disparity(left, right)     # left-right checked
    flow, ok = jaxloc.classical.dense_flow(img_t, img_t1)         # forward-backward checked
    target8, conf8 = jaxloc.classical.block_targets(flow, ok)      # the VO's 1/8 grid
"""

from jaxloc.classical._opencv import (
    ClassicalConfig as ClassicalConfig,
    block_targets as block_targets,
    dense_flow as dense_flow,
    stereo_disparity as stereo_disparity,
    to_uint8 as to_uint8,
)
