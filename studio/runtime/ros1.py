"""The ROS 1 node: studio.runtime.node's core on rospy. With studio.runtime.ros2, the only modules importing ROS.

Subscribes to `image` (a relative name: remap it, `image:=/camera/rgb/image_raw`, or give `~image_topic`) as a
typed sensor_msgs/Image or CompressedImage (`rostopic info` shows the type), or with `image_type: any` as
rospy.AnyMsg, reading either type from the connection header. Publishes, in the node's private namespace:

- `~<name>/probability` (std_msgs/Float32) every frame: p (NaN when unsure), queue RESULT_QUEUE;
- `~<name>/state` (std_msgs/String) and `~<name>/positive` (std_msgs/Bool), latched, on events only;
- `~results` (diagnostic_msgs/DiagnosticArray) every frame: the IMAGE's header (stamp, frame_id: message_filters
  pairs it with the image) and one status per recognizer (name; message: the tracked state; values p, unsure,
  verdict, state, smoothed, label, score, frame);
- `~summary` (std_msgs/String, latched): JSON of every recognizer's state, on events and once a second;
- `/diagnostics` (diagnostic_msgs/DiagnosticArray) once a second (studio.runtime.node_health).

Services `~reload` and `~reset` (std_srvs/Trigger). Parameters: the options of studio.runtime.node_options as
`~name` (a set parameter wins over the command line). The node checks the master once a second: when it has
gone (a roscore restart forgets every registration, and rospy never registers again) the node exits with status 1,
so roslaunch's `respawn="true"` or systemd starts it afresh against the new master.
"""

from __future__ import annotations

import os
import time
import xmlrpc.client
from typing import Any

import rospy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Bool, Float32, Header, String
from std_srvs.srv import Trigger, TriggerResponse

from studio.runtime.node import RESULT_QUEUE, Incoming, NodeCore, Outputs, nan_or
from studio.runtime.node_health import Status
from studio.runtime.node_options import NodeSettings, settings_from

#: consecutive failed master checks (one a second) before the node gives up on it
MASTER_MISSES = 3
EXIT_MASTER_LOST = 1


class _Log:
    def info(self, msg: str) -> None:
        rospy.loginfo(msg)

    def warn(self, msg: str) -> None:
        rospy.logwarn(msg)

    def error(self, msg: str) -> None:
        rospy.logerr(msg)


def own_argv(argv: list[str]) -> list[str]:
    """The command line without what roslaunch adds (`__name:=`, `__log:=`, remaps): rospy.myargv."""
    return list(rospy.myargv(argv))


def settings(flags: dict[str, Any]) -> NodeSettings:
    """The node's settings: `~name` parameters where set, else the flags (call after init_node)."""

    def param(name: str) -> Any:
        key = "~" + name
        return rospy.get_param(key) if rospy.has_param(key) else None

    return settings_from(flags, param, ros=1)


def master_online(uri: str | None = None, timeout: float = 2.0) -> bool:
    """Whether the master answers getPid within `timeout` (rosgraph's check has no timeout: a host that went
    away would hang the timer)."""

    class _Transport(xmlrpc.client.Transport):
        def make_connection(self, host: Any) -> Any:
            conn = super().make_connection(host)
            conn.timeout = timeout
            return conn

    try:
        code, _, _ = xmlrpc.client.ServerProxy(
            uri or os.environ.get("ROS_MASTER_URI", "http://localhost:11311"), transport=_Transport()
        ).getPid(rospy.get_name())
        return code == 1
    except Exception:
        return False


class Node:
    """The publishers, subscriber, services and timer around one NodeCore."""

    def __init__(self, core: NodeCore) -> None:
        self.core = core
        topic = core.settings.image_topic
        self.prob, self.state, self.positive = {}, {}, {}
        for name, t in core.topics.items():
            self.prob[name] = rospy.Publisher(f"~{t}/probability", Float32, queue_size=RESULT_QUEUE)
            self.state[name] = rospy.Publisher(f"~{t}/state", String, queue_size=1, latch=True)
            self.positive[name] = rospy.Publisher(f"~{t}/positive", Bool, queue_size=1, latch=True)
        self.results = rospy.Publisher("~results", DiagnosticArray, queue_size=RESULT_QUEUE)
        self.summary = rospy.Publisher("~summary", String, queue_size=1, latch=True)
        self.diagnostics = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=10)
        self.reload_srv = rospy.Service("~reload", Trigger, self._on_reload)
        self.reset_srv = rospy.Service("~reset", Trigger, self._on_reset)
        self.master_lost = False
        self._misses = 0
        core.resolved_topic = rospy.resolve_name(topic)
        core.start(self._publish)
        kind = core.settings.resolved_image_type()
        cls = {"raw": Image, "compressed": CompressedImage, "any": rospy.AnyMsg}[kind]
        self.sub = rospy.Subscriber(topic, cls, self._on_image, queue_size=1, buff_size=2**26)
        core.resolved_topic = self.sub.resolved_name
        core.image_transport = f"{'AnyMsg' if kind == 'any' else cls.__name__}, TCPROS queue 1"
        self.summary.publish(String(core.summary_json()))
        self.timer = rospy.Timer(rospy.Duration(1.0), self._tick)

    def _on_image(self, msg: Any) -> None:
        now = rospy.get_time()
        if isinstance(msg, rospy.AnyMsg):
            msgtype = msg._connection_header["type"]
            cls = {"sensor_msgs/Image": Image, "sensor_msgs/CompressedImage": CompressedImage}.get(msgtype)
            if cls is None:
                rospy.logerr_throttle(
                    5.0, f"studio: {self.sub.resolved_name} carries {msgtype}, not an image"
                )
                return
            msg = cls().deserialize(msg._buff)
        else:
            msgtype = msg._type
        self.core.offer(Incoming(msg, msgtype, now))

    def _publish(self, out: Outputs) -> None:
        for r in out.results:
            self.prob[r.name].publish(Float32(nan_or(r.p)))
        stamp = rospy.Time(out.header.sec, out.header.nanosec)
        self.results.publish(
            DiagnosticArray(
                header=Header(stamp=stamp, frame_id=out.header.frame_id),
                status=_statuses(out.result_statuses()),
            )
        )
        for ev in out.events:
            self.state[ev.name].publish(String(ev.state))
            self.positive[ev.name].publish(Bool(ev.positive))
        if out.summary is not None:
            self.summary.publish(String(out.summary))

    def _tick(self, _event: Any) -> None:
        if rospy.is_shutdown():
            return
        if master_online():
            self._misses = 0
        else:
            self._misses += 1
            if self._misses >= MASTER_MISSES:
                rospy.logfatal(
                    f"studio: the ROS master {os.environ.get('ROS_MASTER_URI', '')} is gone: exiting "
                    f"(status {EXIT_MASTER_LOST}) so that respawn starts the node against the new one"
                )
                self.master_lost = True
                rospy.signal_shutdown("master lost")
                return
        if self.core.settings.watch_files:
            self.core.check_files()
        self.diagnostics.publish(
            DiagnosticArray(header=Header(stamp=rospy.Time.now()), status=_statuses(self.core.diagnostics()))
        )
        self.summary.publish(String(self.core.summary_json()))

    def _on_reload(self, _req: Any) -> TriggerResponse:
        ok, message = self.core.reload(reason="reload service")
        return TriggerResponse(success=ok, message=message)

    def _on_reset(self, _req: Any) -> TriggerResponse:
        self.summary.publish(String(self.core.reset()))
        return TriggerResponse(success=True, message="tracking reset")


def _statuses(statuses: list[Status]) -> list[DiagnosticStatus]:
    return [
        DiagnosticStatus(
            level=s.level,
            name=s.name,
            message=s.message,
            hardware_id=s.hardware_id,
            values=[KeyValue(k, v) for k, v in s.values],
        )
        for s in statuses
    ]


def run(flags: dict[str, Any], node_name: str = "studio") -> int:
    """Start the node and spin until shutdown; 0, or EXIT_MASTER_LOST when the master went away."""
    rospy.init_node(node_name, anonymous=False, disable_signals=False)  # sys.argv: remaps, __name, __log
    core = NodeCore(settings(flags), rospy.get_name(), _Log())
    node = Node(core)
    rospy.loginfo(
        f"studio: {len(core.paths)} recognizers on {node.sub.resolved_name} "
        f"({core.settings.resolved_image_type()}, threads {core.settings.threads or 'default'})"
    )
    try:
        rospy.spin()
    finally:
        node.timer.shutdown()
        core.stop()
    time.sleep(0.1)  # rospy's shutdown hooks log from their own threads
    return EXIT_MASTER_LOST if node.master_lost else 0
