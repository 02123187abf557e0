"""The ROS 2 node: studio.runtime.node's core on rclpy (the `[ros2]` extra: ROS 2 Jazzy's wheels, no ROS install).

A `Node` subclass as rclpy's examples write one: parameters declared up front with descriptions (every option of
studio.runtime.node_options, so `--ros-args -p threads:=2` and `--params-file` work as rclpy parses them; a set
parameter wins over the command-line flag), QoS profiles named, publishers made once. The topics are ROS 1's,
under the node's name (`/<ns>/<node>/...`):

- `~/<name>/probability` (std_msgs/Float32) every frame, p (NaN when unsure); RELIABLE, depth RESULT_QUEUE;
- `~/<name>/state` (std_msgs/String), `~/<name>/positive` (std_msgs/Bool) on events, and `~/summary`
  (std_msgs/String, JSON, on events and once a second): TRANSIENT_LOCAL depth 1, ROS 1's latch — a subscriber that
  comes late (with TRANSIENT_LOCAL durability itself) gets the current state at once;
- `~/results` (diagnostic_msgs/DiagnosticArray) every frame: the image's header and one status per recognizer
  (see studio.runtime.ros1); RELIABLE, depth RESULT_QUEUE;
- `~/<name>/probabilities` (std_msgs/Float32MultiArray) every frame: one probability per state, dim i's label
  naming state i (size 1 each, so data[i] is that state's p); RELIABLE, depth RESULT_QUEUE;
- `/diagnostics` (diagnostic_msgs/DiagnosticArray) once a second;
- a continuous (progress) recognizer has, instead of probability / probabilities / state / positive,
  `~/<name>/progress` (std_msgs/Float32) every frame (the tracked progress, NaN before the first answered frame;
  RELIABLE, depth RESULT_QUEUE) and `~/<name>/event` (std_msgs/String, TRANSIENT_LOCAL: the frame's last event,
  started / halfway / done / reset, all of a frame's events on ~results; `unknown` after a reset); see
  studio.runtime.node_progress.

The image topic (`image`, a relative name: `--ros-args -r image:=/camera/image_raw`, or `image_topic`) is read
with the sensor-data profile (BEST_EFFORT, depth 5): a camera driver publishes BEST_EFFORT, and a RELIABLE
subscriber would get nothing from it; `reliable:=true` for a RELIABLE-only publisher. Its type (image_type auto)
comes from the resolved name (`-r image:=/cam/image_raw/compressed` is a CompressedImage), else from the graph once
a publisher appears (the subscription is made again when it offers the other type); a topic with no publisher for
5 s is a WARN naming it and the type expected. The message-lost event counts frames lost in transport.

Services `~/reload` and `~/reset` (std_srvs/Trigger; reset publishes `unknown` on every `~/<name>/state`). The
tracking parameters (ema_alpha, p_high, p_low, min_dwell) change at run time (`ros2 param set`), checked as the
recognizer file's own; the others are read-only. SIGINT / SIGTERM end the spin (ExternalShutdownException in
Jazzy): the node stops its worker and exits 0.
"""

from __future__ import annotations

from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Bool, Float32, Float32MultiArray, Header, MultiArrayDimension, String
from std_srvs.srv import Trigger

from studio.runtime.node import LIVE_TRACKING, RESULT_QUEUE, UNKNOWN, NodeCore
from studio.runtime.node_health import Status
from studio.runtime.node_image import COMPRESSED, RAW, image_type_for
from studio.runtime.node_options import BY_NAME, convert, options_for, settings_from
from studio.runtime.node_outputs import Incoming, Outputs, nan_or

LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)
RESULTS = QoSProfile(depth=RESULT_QUEUE, reliability=ReliabilityPolicy.RELIABLE)
IMAGES_RELIABLE = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)


class _Log:
    def __init__(self, logger: Any) -> None:
        self.logger = logger

    def info(self, msg: str) -> None:
        self.logger.info(msg)

    def warn(self, msg: str) -> None:
        self.logger.warning(msg)

    def error(self, msg: str) -> None:
        self.logger.error(msg)


class StudioNode(Node):
    """Recognizers on one camera topic; flags: the command line's option values (None: not given)."""

    def __init__(self, flags: dict[str, Any], node_name: str = "studio") -> None:
        super().__init__(node_name)
        for opt in options_for(2):
            given = flags.get(opt.name)
            value = opt.default if given is None or given == [] else given
            typed = value is not None and value != []
            self.declare_parameter(
                opt.name,
                (list(value) if isinstance(value, (list, tuple)) else value) if typed else None,
                # any type: a wrong-typed -p reaches node_options.convert (a user error naming it), not rclpy
                ParameterDescriptor(
                    description=opt.help, dynamic_typing=True, read_only=opt.name not in LIVE_TRACKING
                ),
            )
        settings = settings_from({}, lambda name: self.get_parameter(name).value, ros=2)
        self.core = NodeCore(settings, self.get_fully_qualified_name(), _Log(self.get_logger()))
        core = self.core
        discrete = {n: t for n, t in core.topics.items() if n not in core.continuous}
        self.prob = {
            n: self.create_publisher(Float32, f"~/{t}/probability", RESULTS) for n, t in discrete.items()
        }
        self.state = {n: self.create_publisher(String, f"~/{t}/state", LATCHED) for n, t in discrete.items()}
        self.positive = {
            n: self.create_publisher(Bool, f"~/{t}/positive", LATCHED) for n, t in discrete.items()
        }
        self.probs = {
            n: self.create_publisher(Float32MultiArray, f"~/{t}/probabilities", RESULTS)
            for n, t in discrete.items()
        }
        progressing = {n: core.topics[n] for n in core.continuous}
        self.progress = {
            n: self.create_publisher(Float32, f"~/{t}/progress", RESULTS) for n, t in progressing.items()
        }
        self.event = {
            n: self.create_publisher(String, f"~/{t}/event", LATCHED) for n, t in progressing.items()
        }
        self.results = self.create_publisher(DiagnosticArray, "~/results", RESULTS)
        self.summary = self.create_publisher(String, "~/summary", LATCHED)
        self.diagnostics = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self.create_service(Trigger, "~/reload", self._on_reload)
        self.create_service(Trigger, "~/reset", self._on_reset)
        core.start(self._publish)
        self.sub: Any = None
        self.kind = ""
        self.resolved = self.resolve_topic_name(settings.image_topic)
        core.resolved_topic = self.resolved
        self._subscribe(image_type_for(settings.image_type, self.resolved, self._offered()))
        self._since = core.health.clock()  # since when there is no publisher, for the WARN
        self._warned = False
        self.summary.publish(String(data=core.summary_json()))
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.timer = self.create_timer(1.0, self._tick)
        self.get_logger().info(
            f"studio: {len(core.paths)} recognizers on {self.sub.topic_name} ({self.kind}, "
            f"{'RELIABLE' if settings.reliable else 'sensor-data QoS'}, threads {settings.threads or 'default'})"
        )

    def _offered(self) -> list[str]:
        """The types the image topic's publishers offer, from the graph (empty while none has appeared; the
        node's own subscription is not counted)."""
        return sorted({info.topic_type for info in self.get_publishers_info_by_topic(self.resolved)})

    def _subscribe(self, kind: str) -> None:
        """(Re)subscribe to the image topic as `kind` (raw or compressed), counting lost messages."""
        settings = self.core.settings
        if self.sub is not None:
            self.destroy_subscription(self.sub)
        cls = CompressedImage if kind == "compressed" else Image
        self.kind, self.msgtype = kind, COMPRESSED if kind == "compressed" else RAW
        qos = IMAGES_RELIABLE if settings.reliable else qos_profile_sensor_data
        events = SubscriptionEventCallbacks(message_lost=lambda info: self.core.health.lost(info.total_count))
        self.sub = self.create_subscription(
            cls, settings.image_topic, self._on_image, qos, event_callbacks=events
        )
        self.core.resolved_topic = self.sub.topic_name
        self.core.image_transport = (
            f"{cls.__name__}, {'RELIABLE depth 5' if settings.reliable else 'sensor-data QoS'}"
        )

    def _on_image(self, msg: Any) -> None:
        now = self.get_clock().now().nanoseconds * 1e-9
        self.core.offer(Incoming(msg, self.msgtype, now))

    def _check_camera(self) -> None:
        """No publisher yet: the type the graph offers (auto), and once, after 5 s, a WARN naming the topic."""
        if self.sub.get_publisher_count() > 0:
            self._warned, self._since = False, self.core.health.clock()
            return
        if self.core.settings.image_type == "auto":
            offered = self._offered()
            kind = image_type_for("auto", self.resolved, offered)
            if offered and kind != self.kind:
                self.get_logger().info(
                    f"studio: {self.resolved} is published as {', '.join(offered)}: subscribing as {kind}"
                )
                self._subscribe(kind)
                return
        line = self.core.no_publisher_warning(0, self.msgtype, self._since) if not self._warned else None
        if line is not None:
            self._warned = True
            self.get_logger().warning(line)

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        """`ros2 param set`: the tracking values apply at once, all or none, with the file's checks."""
        changes = {}
        for p in params:
            if p.name in LIVE_TRACKING:
                try:
                    changes[p.name] = convert(BY_NAME[p.name], p.value)
                except ValueError as err:
                    return SetParametersResult(successful=False, reason=str(err))
        if not changes:
            return SetParametersResult(successful=True)
        ok, reply = self.core.set_tracking(changes)
        if ok:
            self.summary.publish(String(data=self.core.summary_json()))
        return SetParametersResult(successful=ok, reason=reply)

    def _publish_unknown(self, topics: list[str]) -> None:
        for name, t in self.core.topics.items():
            if t in topics:
                (self.state[name] if name in self.state else self.event[name]).publish(String(data=UNKNOWN))

    def _publish(self, out: Outputs) -> None:
        for r in out.results:
            self.prob[r.name].publish(Float32(data=nan_or(r.p)))
            self.probs[r.name].publish(_probabilities(r.probs))
        header = Header(frame_id=out.header.frame_id)
        header.stamp.sec, header.stamp.nanosec = out.header.sec, out.header.nanosec
        self.results.publish(DiagnosticArray(header=header, status=_statuses(out.result_statuses())))
        for ev in out.events:
            self.state[ev.name].publish(String(data=ev.state))
            self.positive[ev.name].publish(Bool(data=ev.positive))
        for p in out.progress:
            self.progress[p.name].publish(Float32(data=nan_or(p.progress)))
            if p.events:  # latched depth 1: the frame's last event (all of them are on ~results)
                self.event[p.name].publish(String(data=p.events[-1].name))
        if out.summary is not None:
            self.summary.publish(String(data=out.summary))

    def _tick(self) -> None:
        self._check_camera()
        cleared = self.core.check_window()
        if cleared:
            self._publish_unknown(cleared)
        if self.core.settings.watch_files:
            self.core.check_files()
        header = Header(stamp=self.get_clock().now().to_msg())
        self.diagnostics.publish(DiagnosticArray(header=header, status=_statuses(self.core.diagnostics())))
        self.summary.publish(String(data=self.core.summary_json()))

    def _on_reload(self, _request: Any, response: Any) -> Any:
        response.success, response.message = self.core.reload(reason="reload service")
        return response

    def _on_reset(self, _request: Any, response: Any) -> Any:
        self.summary.publish(String(data=self.core.reset()))
        self._publish_unknown(list(self.core.topics.values()))
        response.success, response.message = True, "tracking reset"
        return response

    def destroy_node(self) -> None:
        self.core.stop()
        super().destroy_node()


def _probabilities(probs: tuple[tuple[str, float], ...]) -> Float32MultiArray:
    msg = Float32MultiArray(data=[float(p) for _, p in probs])
    msg.layout.dim = [MultiArrayDimension(label=st, size=1, stride=1) for st, _ in probs]
    return msg


def _statuses(statuses: list[Status]) -> list[DiagnosticStatus]:
    return [
        DiagnosticStatus(
            level=bytes([s.level]),
            name=s.name,
            message=s.message,
            hardware_id=s.hardware_id,
            values=[KeyValue(key=k, value=v) for k, v in s.values],
        )
        for s in statuses
    ]


def run(flags: dict[str, Any], ros_args: list[str], node_name: str = "studio") -> int:
    """Init rclpy with the ROS arguments (`--ros-args ...`), spin the node until SIGINT / shutdown; 0."""
    rclpy.init(args=["studio", *ros_args])
    node = None
    try:
        node = StudioNode(flags, node_name)
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0
