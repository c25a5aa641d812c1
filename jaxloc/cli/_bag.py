"""The ROS bag options shared by ``jaxloc run`` and ``jaxloc info``."""

from __future__ import annotations

import argparse

__all__ = ["add_bag_arguments", "bag_options"]


def add_bag_arguments(p: argparse.ArgumentParser) -> None:
    """``--calib``, ``--left``, ``--right``, ``--gt-topic`` in their own help group."""
    bag = p.add_argument_group("ROS bags (.bag, ROS 2 bag folder, .db3, .mcap)")
    bag.add_argument("--calib", default=None, help="stereo calibration YAML (Kalibr camchain or ORB-SLAM3 settings)")
    bag.add_argument("--left", default=None, metavar="TOPIC", help="left image topic (default: the calibration's rostopic)")
    bag.add_argument("--right", default=None, metavar="TOPIC", help="right image topic (default: the calibration's rostopic)")
    bag.add_argument("--gt-topic", default=None, metavar="TOPIC", help="pose topic with ground truth")


def bag_options(args: argparse.Namespace, fmt: str | None = None) -> dict:
    """Loader options for a ROS bag from the bag arguments; an error when any is given for
    a sequence that is not a bag."""
    from jaxloc.data import detect_format
    from jaxloc.errors import JaxlocError

    given = {k: getattr(args, k) for k in ("calib", "left", "right", "gt_topic") if getattr(args, k) is not None}
    if (fmt or detect_format(args.seq_dir)) != "rosbag":
        if given:
            flags = ", ".join("--" + k.replace("_", "-") for k in given)
            raise JaxlocError(args.seq_dir, f"{flags} apply to ROS bags only; this is not a bag")
        return {}
    return given
