"""The ROS nodes' options: one table read by the CLI (`studio ros1` / `studio ros2` flags) and by both adapters
(ROS 2 parameters declared with these descriptions, ROS 1 `~private` parameters), so a flag, a `-p name:=value`,
a params file and a launch file's `<param>` all mean the same thing.

Precedence: a ROS parameter that was set (ROS 2 `--ros-args -p` / `--params-file`, ROS 1 `~name` on the parameter
server) wins over the flag; the flag wins over the default. Imports neither rospy nor rclpy.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

from studio.runtime.scorers import MAX_THREADS, thread_count_problem  # noqa: F401  (MAX_THREADS: for the CLI)

#: how the node reads the image topic: a typed subscription (raw Image or CompressedImage), or ROS 1's AnyMsg
IMAGE_TYPES = ("auto", "raw", "compressed", "any")
BACKEND_CHOICES = ("auto", "torch", "onnx")


class NodeOptionError(ValueError):
    """An option value the node cannot run with; the message names the option."""


@dataclass(frozen=True)
class Option:
    """One option: its parameter name (the flag is --name-with-dashes), type, default and what it does."""

    name: str
    kind: str  # str, float, int, bool, strlist
    default: Any
    help: str
    ros: tuple[int, ...] = (1, 2)  # which nodes have it

    @property
    def flag(self) -> str:
        return "--" + self.name.replace("_", "-")


OPTIONS: tuple[Option, ...] = (
    Option(
        "recognizers",
        "strlist",
        [],
        "recognizer JSON files (studio export); a ROS parameter may be a list or one string of paths",
    ),
    Option(
        "image_topic",
        "str",
        "image",
        "the camera topic; the default is a relative name to remap (image:=/camera/rgb/image_raw)",
    ),
    Option(
        "image_type",
        "str",
        "auto",
        "raw (sensor_msgs/Image), compressed (CompressedImage) or auto: compressed when the topic ends in "
        "/compressed, else raw; ROS 1 also takes any (either type, read from the connection header)",
    ),
    Option(
        "reliable",
        "bool",
        False,
        "subscribe to images with RELIABLE QoS instead of the sensor-data profile (BEST_EFFORT, depth 5); "
        "only for a camera that publishes RELIABLE",
        ros=(2,),
    ),
    Option(
        "ema_alpha", "float", None, "override the recognizers' tracking: smoothing weight of the newest frame"
    ),
    Option("p_high", "float", None, "override: smoothed p needed to enter the positive state"),
    Option("p_low", "float", None, "override: smoothed p needed to enter the negative state"),
    Option("min_dwell", "float", None, "override: seconds a new state must hold before it is published"),
    Option(
        "threads",
        "int",
        1,
        "intra-op threads for the model (torch, onnxruntime with spinning off, OpenCV); 0: the libraries' "
        "defaults, which keep a core busy spinning (default 1: bench/node.py measures why)",
    ),
    Option("backend", "str", "auto", "auto (torch where installed, else the ONNX tower), torch or onnx"),
    Option("device", "str", None, "torch device for the models (default: the GPU if there is one)"),
    Option(
        "allow_weights_mismatch",
        "bool",
        False,
        "load a recognizer whose model weights differ from those it was tuned with (as for `studio predict`)",
    ),
    Option(
        "health_window",
        "float",
        5.0,
        "seconds of frames /diagnostics reflects: ERROR when every frame of the window failed (and the latched "
        "states turn unknown), WARN when some did",
    ),
    Option(
        "watch_files",
        "bool",
        True,
        "reload a recognizer when its file changes (checked every second; a bad file is refused and the old "
        "recognizer keeps running)",
    ),
)

BY_NAME = {o.name: o for o in OPTIONS}
METAVARS = {
    "image_topic": "T",
    "ema_alpha": "A",
    "p_high": "P",
    "p_low": "P",
    "min_dwell": "SECONDS",
    "threads": "N",
    "device": "DEV",
    "health_window": "SECONDS",
}


def options_for(ros: int) -> tuple[Option, ...]:
    return tuple(o for o in OPTIONS if ros in o.ros)


@dataclass(frozen=True)
class NodeSettings:
    """What a node runs with, whichever way each value came in."""

    recognizers: tuple[str, ...]
    image_topic: str = "image"
    image_type: str = "auto"
    reliable: bool = False
    ema_alpha: float | None = None
    p_high: float | None = None
    p_low: float | None = None
    min_dwell: float | None = None
    threads: int = 1
    backend: str = "auto"
    device: str | None = None
    allow_weights_mismatch: bool = False
    watch_files: bool = True
    health_window: float = 5.0
    extra: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if not self.recognizers:
            raise NodeOptionError(
                "no recognizer files: give RECOGNIZER.json on the command line or the `recognizers` parameter"
            )
        if not self.image_topic:
            raise NodeOptionError("image_topic must not be empty")
        if self.image_type not in IMAGE_TYPES:
            raise NodeOptionError(
                f"image_type must be one of {', '.join(IMAGE_TYPES)}, not {self.image_type!r}"
            )
        if self.backend not in BACKEND_CHOICES:
            raise NodeOptionError(
                f"backend must be one of {', '.join(BACKEND_CHOICES)}, not {self.backend!r}"
            )
        if not (isinstance(self.health_window, (int, float)) and 0 < self.health_window <= 3600):
            raise NodeOptionError(f"health_window must be in (0, 3600] seconds, not {self.health_window!r}")
        check_threads(self.threads)
        from studio.runtime.tracker import TrackingError, check_setting

        # checked as the recognizer file's `tracking` block is (p_high ≥ 0.5 ≥ p_low, ...)
        for name, value in self.tracking_overrides().items():
            if value is not None:
                try:
                    check_setting(name, value, label="min_dwell" if name == "min_dwell_s" else name)
                except TrackingError as err:
                    raise NodeOptionError(str(err)) from None

    def tracking_overrides(self) -> dict[str, float | None]:
        """The TrackerSettings overrides (None: the recognizer's own)."""
        return {
            "ema_alpha": self.ema_alpha,
            "p_high": self.p_high,
            "p_low": self.p_low,
            "min_dwell_s": self.min_dwell,
        }

    @property
    def backend_arg(self) -> str | None:
        """Recognizer.load's backend (None: choose)."""
        return None if self.backend == "auto" else self.backend

    @property
    def threads_arg(self) -> int | None:
        """Recognizer.load's threads (None: the libraries' defaults)."""
        return self.threads or None


def check_threads(threads: Any, name: str = "threads") -> int:
    """threads as an int in 0..MAX_THREADS (0: the libraries' defaults); NodeOptionError names it otherwise."""
    why = thread_count_problem(threads, name)
    if why:
        raise NodeOptionError(why)
    return threads


def convert(option: Option, value: Any) -> Any:
    """A value from a flag or a ROS parameter → the option's type (NodeOptionError names the option).

    A ROS parameter is typed by whoever wrote the launch or params file, so its type is checked here, not trusted:
    a bool is not a number, a list is not a string, a number is not a bool (ROS 2 declares every option with
    dynamic typing so that a wrong type reaches this check instead of an rclpy traceback)."""
    if value is None:
        return None
    wrong = NodeOptionError(
        f"parameter {option.name!r} must be {option.kind} ({_KIND_WORDS[option.kind]}), not {value!r}"[:300]
    )
    try:
        if option.kind == "strlist":
            if isinstance(value, str):
                return [v for v in value.replace(",", " ").split() if v]
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
                raise wrong
            return [str(v) for v in value]
        if option.kind == "bool":
            if isinstance(value, str):
                low = value.strip().lower()
                if low not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError(value)
                return low in ("true", "1", "yes")
            if not isinstance(value, bool) and value not in (0, 1):  # 0 / 1 as a YAML file may write them
                raise wrong
            return bool(value)
        if isinstance(value, bool) or not isinstance(value, (int, float, str)):
            raise wrong
        if option.kind == "int":
            if isinstance(value, float) and not value.is_integer():
                raise ValueError(value)
            return int(value)
        if option.kind == "float":
            out = float(value)
            if math.isnan(out):
                return None  # NaN: unset (a params file cannot say None for a double)
            if math.isinf(out):
                raise ValueError(value)
            return out
        if not isinstance(value, str):
            raise wrong
        return value
    except (TypeError, ValueError, OverflowError):
        raise wrong from None


_KIND_WORDS = {
    "str": "a string",
    "strlist": "a list of strings (or one string of paths)",
    "bool": "true or false",
    "int": "a whole number",
    "float": "a number",
}


def settings_from(
    flags: Mapping[str, Any], ros_param: Callable[[str], Any], ros: int, **extra: Any
) -> NodeSettings:
    """flags: the CLI's values (None / [] when not given); ros_param(name): a set ROS parameter, else None."""
    values: dict[str, Any] = {}
    for opt in options_for(ros):
        given = convert(opt, ros_param(opt.name))
        if given is None or given == []:
            given = convert(opt, flags.get(opt.name))
        if given is None or given == []:
            given = opt.default
        values[opt.name] = tuple(given) if opt.kind == "strlist" else given
    known = {f.name for f in fields(NodeSettings)}
    return NodeSettings(**{k: v for k, v in values.items() if k in known}, extra=dict(extra))


def add_cli_options(parser: Any, ros: int) -> None:
    """The options as argparse flags (defaults None, so a ROS parameter or the table's default can fill in)."""
    for opt in options_for(ros):
        if opt.name == "recognizers":
            parser.add_argument("recognizers", nargs="*", metavar="RECOGNIZER.json", help=opt.help)
        elif opt.kind == "bool":
            state = "on" if opt.default else "off"
            parser.add_argument(
                opt.flag,
                dest=opt.name,
                default=None,
                action=argparse.BooleanOptionalAction,
                help=f"{opt.help} (default {state})",
            )
        else:
            kind = {"float": float, "int": int, "str": str}[opt.kind]
            choices = {"image_type": IMAGE_TYPES, "backend": BACKEND_CHOICES}.get(opt.name)
            if opt.name == "image_type" and ros == 2:
                choices = IMAGE_TYPES[:3]
            default = "" if opt.default is None else f" (default {opt.default})"
            metavar = METAVARS.get(opt.name) if choices is None else None
            parser.add_argument(
                opt.flag,
                dest=opt.name,
                type=kind,
                choices=choices,
                default=None,
                metavar=metavar,
                help=opt.help + default,
            )
