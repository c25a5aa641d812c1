"""Baselines outside the dense pipeline: ORB-VO, sparse ORB stereo VO with PnP-RANSAC
(the sparse-feature counterpart of the paper's ORB-SLAM3 row).

    seq = open_for_orb(path, OrbVoConfig())
    result = run_orb_vo(seq)            # tracked frames only; result.tracking_failed
    write_orb_outputs(seq, OrbVoConfig(), out_dir, result)
"""

from jaxloc.baselines._orb_vo import (
    OrbVoConfig as OrbVoConfig,
    OrbVoResult as OrbVoResult,
    open_for_orb as open_for_orb,
    run_orb_vo as run_orb_vo,
    stereo_points as stereo_points,
    tracked_length_m as tracked_length_m,
    write_orb_outputs as write_orb_outputs,
)
