"""The ROS 1 node: studio.runtime.node's core on rospy. With studio.runtime.ros2, the only modules importing ROS.

Subscribes to `image` (a relative name: remap it, `image:=/camera/rgb/image_raw`, or give `~image_topic`) as a
typed sensor_msgs/Image or CompressedImage (`rostopic info` shows the type): with `image_type: auto`, the type the
RESOLVED name says (`image:=/cam/image_raw/compressed`), else the type its publishers registered with the master
(asked again until one appears; the subscription is made again when it is the other type); with `image_type: any`
as rospy.AnyMsg, reading either type from the connection header. No publisher for 5 s: a WARN naming the topic
and the type expected. Publishes, in the node's private namespace:

- `~<name>/probability` (std_msgs/Float32) every frame: p (NaN when unsure), queue RESULT_QUEUE;
- `~<name>/probabilities` (std_msgs/Float32MultiArray) every frame: one p per state, dim i's label naming state i;
- `~<name>/state` (std_msgs/String) and `~<name>/positive` (std_msgs/Bool), latched, on events only (`unknown` on
  the state after `~reset` or a window of frames none of which could be answered);
- `~results` (diagnostic_msgs/DiagnosticArray) every frame: the IMAGE's header (stamp, frame_id: message_filters
  pairs it with the image) and one status per recognizer (name; message: the tracked state; values p, unsure,
  verdict, says, state, smoothed, label, score, frame, p[STATE] per state; a continuous one: progress, raw,
  level, score, nearer, events, frame);
- `~summary` (std_msgs/String, latched): JSON of every recognizer's state, on events and once a second;
- `/diagnostics` (diagnostic_msgs/DiagnosticArray) once a second (studio.runtime.node_health);
- a continuous (progress) recognizer has, instead of probability / probabilities / state / positive,
  `~<name>/progress` (std_msgs/Float32) every frame (the tracked progress, NaN before the first answered frame)
  and `~<name>/event` (std_msgs/String, latched: the last event's name (one per frame; a frame that
  fires two has both on ~results), started / halfway / done / reset;
  `unknown` after a reset); see studio.runtime.node_progress.

Services `~reload`, `~reset` and `~set_parameters` (std_srvs/Trigger: the tracking parameters ema_alpha, p_high,
p_low and min_dwell are read again from the parameter server — `rosparam set /studio/min_dwell 0.25` then call it —
checked as the recognizer file's own, all or none). Parameters: the options of studio.runtime.node_options as
`~name` (a set parameter wins over the command line, and the command line's `--params-file` over the flags); what
the node runs with is written back as its `~name` parameters. The node checks the master once a second, from
before init_node (a master that dies while rospy registers would leave it retrying for ever): when it has gone (a roscore restart forgets every registration, and rospy never registers again) the node exits with
status 1, so roslaunch's `respawn="true"` or systemd starts it afresh against the new master — which has none of
the launch file's parameters: the shipped launch file passes them on the command line too (args=), and the new
process publishes them again.
"""

from __future__ import annotations

import os
import sys
import threading
import time
import xmlrpc.client
from typing import Any

import rospy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from sensor_msgs.msg import CompressedImage, Image
from std_msgs.msg import Bool, Float32, Float32MultiArray, Header, MultiArrayDimension, String
from std_srvs.srv import Trigger, TriggerResponse

from studio.runtime.node import LIVE_TRACKING, RESULT_QUEUE, UNKNOWN, NodeCore
from studio.runtime.node_health import Status
from studio.runtime.node_image import image_type_for
from studio.runtime.node_options import BY_NAME, NodeOptionError, NodeSettings, convert, settings_from
from studio.runtime.node_outputs import Incoming, Outputs, nan_or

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


#: the ~parameter listing which ~parameters the node wrote back itself (publish_settings)
WRITTEN = "~studio_written"


def settings(flags: dict[str, Any], params_file: dict[str, Any] | None = None) -> NodeSettings:
    """The node's settings: `~name` parameters where set, else the params file's, else the flags (call after
    init_node). A parameter an earlier run of this node wrote back itself (WRITTEN) is not taken as set: a node
    started again with other flags must not run with the old run's values."""
    from_file = params_file or {}
    written = set(rospy.get_param(WRITTEN, []) or [])

    def param(name: str) -> Any:
        key = "~" + name
        if name not in written and rospy.has_param(key):
            return rospy.get_param(key)
        return from_file.get(name)

    return settings_from(flags, param, ros=1)


def publish_settings(s: NodeSettings) -> None:
    """Write what the node runs with back as its ~parameters (a new master after a roscore restart has none of
    the launch file's): `rosparam get` shows it, and tools that read them see the truth. Those it wrote are
    listed in WRITTEN and removed again on a clean exit."""
    written = set(rospy.get_param(WRITTEN, []) or [])
    for opt in BY_NAME.values():
        value = getattr(s, opt.name, None)
        if 1 not in opt.ros or value is None:
            continue
        if opt.name not in written and rospy.has_param("~" + opt.name):
            continue  # set by the launch file or the user: theirs
        rospy.set_param("~" + opt.name, " ".join(value) if opt.kind == "strlist" else value)
        written.add(opt.name)
    rospy.set_param(WRITTEN, sorted(written))


def unpublish_settings() -> None:
    """On a clean exit: remove the ~parameters publish_settings wrote (the master may be gone: nothing to do)."""
    try:
        for name in rospy.get_param(WRITTEN, []) or []:
            if rospy.has_param("~" + name):
                rospy.delete_param("~" + name)
        rospy.delete_param(WRITTEN)
    except Exception:
        pass


def master_pid(uri: str | None = None, timeout: float = 2.0) -> int | None:
    """The master's process id, or None when it does not answer getPid within `timeout` (rosgraph's check has no
    timeout: a host that went away would hang the timer). The pid tells a master restarted between two ticks (a
    new master knows none of our topics) from the one we registered with."""

    class _Transport(xmlrpc.client.Transport):
        def make_connection(self, host: Any) -> Any:
            conn = super().make_connection(host)
            conn.timeout = timeout
            return conn

    try:
        code, _, pid = xmlrpc.client.ServerProxy(
            uri or os.environ.get("ROS_MASTER_URI", "http://localhost:11311"), transport=_Transport()
        ).getPid(rospy.get_name())
        return int(pid) if code == 1 else None
    except Exception:
        return None


def master_online(uri: str | None = None, timeout: float = 2.0) -> bool:
    """Whether the master answers getPid within `timeout`."""
    return master_pid(uri, timeout) is not None


class Node:
    """The publishers, subscriber, services and timer around one NodeCore."""

    def __init__(self, core: NodeCore) -> None:
        self.core = core
        topic = core.settings.image_topic
        self.prob, self.state, self.positive, self.probs = {}, {}, {}, {}
        self.progress, self.event = {}, {}
        for name in core.continuous:
            t = core.topics[name]
            self.progress[name] = rospy.Publisher(f"~{t}/progress", Float32, queue_size=RESULT_QUEUE)
            self.event[name] = rospy.Publisher(f"~{t}/event", String, queue_size=1, latch=True)
        for name, t in core.topics.items():
            if name in core.continuous:
                continue
            self.prob[name] = rospy.Publisher(f"~{t}/probability", Float32, queue_size=RESULT_QUEUE)
            self.state[name] = rospy.Publisher(f"~{t}/state", String, queue_size=1, latch=True)
            self.probs[name] = rospy.Publisher(
                f"~{t}/probabilities", Float32MultiArray, queue_size=RESULT_QUEUE
            )
            self.positive[name] = rospy.Publisher(f"~{t}/positive", Bool, queue_size=1, latch=True)
        self.results = rospy.Publisher("~results", DiagnosticArray, queue_size=RESULT_QUEUE)
        self.summary = rospy.Publisher("~summary", String, queue_size=1, latch=True)
        self.diagnostics = rospy.Publisher("/diagnostics", DiagnosticArray, queue_size=10)
        self.reload_srv = rospy.Service("~reload", Trigger, self._on_reload)
        self.reset_srv = rospy.Service("~reset", Trigger, self._on_reset)
        self.params_srv = rospy.Service("~set_parameters", Trigger, self._on_set_parameters)
        self.master_lost = False
        self._misses = 0
        self._master_pid = master_pid()  # the master we register with; another pid later is a new master
        self.resolved = rospy.resolve_name(topic)  # remaps applied
        core.resolved_topic = self.resolved
        core.start(self._publish)
        self.sub: Any = None
        self.kind = ""
        self._subscribe(image_type_for(core.settings.image_type, self.resolved, self._offered()))
        self._since = core.health.clock()
        self._warned = False
        self.summary.publish(String(core.summary_json()))
        self.timer = rospy.Timer(rospy.Duration(1.0), self._tick)

    def _offered(self) -> list[str]:
        """The type the image topic's publishers registered with the master (empty while there is none)."""
        try:
            return [t for name, t in rospy.get_published_topics() if name == self.resolved]
        except Exception:  # the master is away: the timer says so
            return []

    def _subscribe(self, kind: str) -> None:
        if self.sub is not None:
            self.sub.unregister()
        cls = {"raw": Image, "compressed": CompressedImage, "any": rospy.AnyMsg}[kind]
        self.kind = kind
        self.sub = rospy.Subscriber(
            self.core.settings.image_topic, cls, self._on_image, queue_size=1, buff_size=2**26
        )
        self.core.resolved_topic = self.sub.resolved_name
        self.core.image_transport = f"{'AnyMsg' if kind == 'any' else cls.__name__}, TCPROS queue 1"

    def _check_camera(self) -> None:
        """No publisher yet: the type the master lists (auto), and once, after 5 s, a WARN naming the topic."""
        if self.sub.get_num_connections() > 0:
            self._warned, self._since = False, self.core.health.clock()
            return
        if self.core.settings.image_type == "auto":
            offered = self._offered()
            kind = image_type_for("auto", self.resolved, offered)
            if offered and kind != self.kind:
                rospy.loginfo(f"studio: {self.resolved} is published as {offered[0]}: subscribing as {kind}")
                self._subscribe(kind)
                return
        expected = "sensor_msgs/Image or CompressedImage" if self.kind == "any" else self.sub.type
        line = None if self._warned else self.core.no_publisher_warning(0, expected, self._since)
        if line is not None:
            self._warned = True
            rospy.logwarn(line)

    def _publish_unknown(self, topics: list[str]) -> None:
        for name, t in self.core.topics.items():
            if t in topics:
                (self.state[name] if name in self.state else self.event[name]).publish(String(UNKNOWN))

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
            self.probs[r.name].publish(_probabilities(r.probs))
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
        for p in out.progress:
            self.progress[p.name].publish(Float32(nan_or(p.progress)))
            if p.events:  # latched depth 1: the frame's last event (all of them are on ~results)
                self.event[p.name].publish(String(p.events[-1].name))
        if out.summary is not None:
            self.summary.publish(String(out.summary))

    def _tick(self, _event: Any) -> None:
        if rospy.is_shutdown():
            return
        pid = master_pid()
        replaced = pid is not None and self._master_pid is not None and pid != self._master_pid
        if pid is not None and not replaced:
            self._misses = 0
        else:
            # a master restarted within a tick (same port, new process) has none of our registrations: as gone
            self._misses = MASTER_MISSES if replaced else self._misses + 1
            if self._misses >= MASTER_MISSES:
                rospy.logfatal(_master_gone())
                self.master_lost = True
                rospy.signal_shutdown("master lost")
                return
        self._check_camera()
        cleared = self.core.check_window()
        if cleared:
            self._publish_unknown(cleared)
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
        self._publish_unknown(list(self.core.topics.values()))
        return TriggerResponse(success=True, message="tracking reset")

    def _on_set_parameters(self, _req: Any) -> TriggerResponse:
        """Read the tracking parameters again from the parameter server and apply those that changed."""
        changes: dict[str, Any] = {}
        try:
            for name in LIVE_TRACKING:
                key = "~" + name
                value = convert(BY_NAME[name], rospy.get_param(key)) if rospy.has_param(key) else None
                current = self.core.live.get(LIVE_TRACKING[name], getattr(self.core.settings, name))
                if value != current:
                    changes[name] = value
        except NodeOptionError as err:
            return TriggerResponse(success=False, message=f"refused, nothing changed: {err}")
        if not changes:
            return TriggerResponse(success=True, message="tracking unchanged")
        ok, message = self.core.set_tracking(changes)
        if ok:
            self.summary.publish(String(self.core.summary_json()))
        return TriggerResponse(success=ok, message=message)


def _probabilities(probs: tuple[tuple[str, float], ...]) -> Float32MultiArray:
    msg = Float32MultiArray(data=[float(p) for _, p in probs])
    msg.layout.dim = [MultiArrayDimension(label=st, size=1, stride=1) for st, _ in probs]
    return msg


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


def _master_gone(when: str = "") -> str:
    return (
        f"studio: the ROS master {os.environ.get('ROS_MASTER_URI', '')} is gone{' ' + when if when else ''}: exiting "
        f"(status {EXIT_MASTER_LOST}) so that respawn starts the node against the new one"
    )


class _StartupWatch:
    """While the node starts (init_node registers, its files load, its topics register), the master is checked once a second as the
    timer does afterwards: gone (MASTER_MISSES misses, or another process) after it was seen, the process exits
    EXIT_MASTER_LOST at once — a call to a master that stopped answering blocks without a timeout, and rospy
    would keep retrying its registrations for ever."""

    def __init__(self) -> None:
        self._done = threading.Event()
        self._first: int | None = None
        self._thread = threading.Thread(target=self._watch, name="studio-master-watch", daemon=True)

    def __enter__(self) -> _StartupWatch:
        self._first = master_pid()  # before init_node: a master that dies within the first second counts
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._done.set()

    def _watch(self) -> None:
        first, misses = self._first, 0
        while not self._done.wait(1.0):
            pid = master_pid()
            if pid is not None and first is None:
                first = pid
            if pid is not None and pid == first:
                misses = 0
                continue
            misses = MASTER_MISSES if pid is not None else misses + 1
            if first is not None and misses >= MASTER_MISSES and not self._done.is_set():
                line = _master_gone("while the node was starting")
                rospy.logfatal(line)
                print(line, file=sys.stderr, flush=True)
                os._exit(EXIT_MASTER_LOST)


def run(flags: dict[str, Any], node_name: str = "studio", params_file: dict[str, Any] | None = None) -> int:
    """Start the node and spin until shutdown; 0, or EXIT_MASTER_LOST when the master went away (while the node
    was starting too: one line saying so, not a traceback)."""
    try:
        with _StartupWatch():  # from before init_node: it blocks until rospy has registered with the master
            # sys.argv: remaps, __name, __log
            rospy.init_node(node_name, anonymous=False, disable_signals=False)
            core = NodeCore(settings(flags, params_file), rospy.get_name(), _Log())
            publish_settings(core.settings)
            node = Node(core)
    except (OSError, rospy.ROSException):
        # the master refused a call (ConnectionRefusedError), or init_node could not read /use_sim_time from it
        # (ROSInitException): it died while the node was starting
        if master_online():
            raise
        line = _master_gone("while the node was starting")
        rospy.logfatal(line)
        if not rospy.core.is_initialized():  # init_node failed: rospy's log goes nowhere yet
            print(line, file=sys.stderr, flush=True)
        rospy.signal_shutdown("master lost")
        time.sleep(0.1)
        return EXIT_MASTER_LOST
    rospy.loginfo(
        f"studio: {len(core.paths)} recognizers on {node.sub.resolved_name} "
        f"({node.kind}, threads {core.settings.threads or 'default'})"
    )
    try:
        rospy.spin()
    finally:
        node.timer.shutdown()
        if not node.master_lost:
            unpublish_settings()
        core.stop()
    time.sleep(0.1)  # rospy's shutdown hooks log from their own threads
    return EXIT_MASTER_LOST if node.master_lost else 0
