"""`studio ros1`: the recognizers as a ROS 1 node (studio.runtime.ros1).

Debian's rospy is built for the system python3, the venv runs its own: appending /usr/lib/python3/dist-packages
AFTER the venv's site-packages lets rospy and its messages load while the venv's numpy (and everything else the
venv has) stays in charge. Only this command does it: a .pth file would expose all of Debian's packages to every
process of the venv.
"""

from __future__ import annotations

import argparse
import sys

DEBIAN_PYTHON = "/usr/lib/python3/dist-packages"


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "ros1",
        help="Run recognizers as a ROS 1 node on a camera topic, publishing the tracked states.",
        description=(
            "Subscribe to a sensor_msgs/Image or CompressedImage topic and publish, per recognizer, "
            "~NAME/probability (Float32, every frame), ~NAME/state (String) and ~NAME/positive (Bool), latched, "
            "on state changes, and ~summary (latched JSON String). Needs ROS 1 (Debian: ros-core python3-rospy "
            "python3-sensor-msgs python3-std-msgs) and a running roscore (ROS_MASTER_URI)."
        ),
    )
    p.add_argument(
        "recognizers", nargs="+", metavar="RECOGNIZER.json", help="recognizer files (studio export)"
    )
    p.add_argument("--image-topic", required=True, metavar="T", help="e.g. /head_camera/rgb/image_raw")
    p.add_argument("--name", default="studio", help="the node's name (default studio)")
    p.add_argument("--ema-alpha", type=float, help="override the recognizers' tracking: smoothing weight")
    p.add_argument("--p-high", type=float, help="override: smoothed p to enter the positive state")
    p.add_argument("--p-low", type=float, help="override: smoothed p to enter the negative state")
    p.add_argument(
        "--min-dwell", type=float, metavar="SECONDS", help="override: how long a new state must hold"
    )
    p.add_argument("--allow-weights-mismatch", action="store_true", help="as for `studio predict`")
    p.add_argument("--device", help="torch device for the models (default: the GPU if there is one)")
    p.set_defaults(func=run_ros1)


def import_rospy() -> None:
    """Make Debian's rospy importable (appended, so the venv's packages win), or say what to install."""
    if DEBIAN_PYTHON not in sys.path:
        sys.path.append(DEBIAN_PYTHON)
    try:
        import rospy  # noqa: F401
        import sensor_msgs.msg  # noqa: F401
        import std_msgs.msg  # noqa: F401
    except ImportError as err:
        raise RuntimeError(
            f"ROS 1 is not installed ({err}); on Debian: apt-get install ros-core python3-rospy "
            "python3-sensor-msgs python3-std-msgs"
        ) from None


def run_ros1(args: argparse.Namespace) -> int:
    from studio.cli.watch_cmd import tracking_overrides
    from studio.runtime import RecognizerSet
    from studio.runtime.tracker import TrackedSet

    overrides = tracking_overrides(args)  # a bad override is refused before ROS or any model
    import_rospy()
    from studio.runtime import ros1

    rset = RecognizerSet.load(
        args.recognizers, device=args.device, allow_weights_mismatch=args.allow_weights_mismatch
    )
    ros1.run(TrackedSet(rset, overrides), args.image_topic, node_name=args.name)
    return 0
