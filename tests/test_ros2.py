"""`studio ros2` on real rclpy (ROS 2 Jazzy's wheels, the `[ros2]` extra) on loopback.

Each test gets a fresh ROS_DOMAIN_ID, discovery limited to this host (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) and
the shipped Fast DDS profile (ros/fastdds_large_frames.xml). The node runs as `python -m studio ros2` in a child
process; this process is the camera and the listener, on its own rclpy Context. Frames are published at 15 Hz,
each once the previous one's stamped result came back, so none is dropped and the assertions need no timing.
The light-install test runs the node in a child where torch and the studio-only extras cannot be imported, on an
exported ONNX tower. Skipped only when rclpy is not installed and not under CI.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from tests import fixtures_models
from tests import fixtures_robot as fr
from tests.workers import ros_domain

tiny_itr = fixtures_models.tiny_itr
REPO = Path(__file__).resolve().parents[1]
PROFILE = REPO / "ros" / "fastdds_large_frames.xml"
HZ = 15.0
STAMP0 = 200.0
#: closed, a 2-frame flip, closed, the real change (15 frames open), a 2-frame flip, open: at 15 Hz a flip lasts
#: 0.13 s, shorter than the 0.5 s dwell; the run of 15 lasts 1 s
SEQ = "c" * 10 + "oo" + "c" * 10 + "o" * 15 + "cc" + "o" * 15
CHANGE = 22
WAIT = 60.0
FIRST_RESEND = 10.0  # s without a result before the first frame is sent again (send_paced)

try:
    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from sensor_msgs.msg import CompressedImage, Image
    from std_msgs.msg import Bool, Float32, String
    from std_srvs.srv import Trigger
except ImportError:  # pragma: no cover - CI installs [ros2]
    if os.environ.get("CI") == "true":
        raise
    pytest.skip("rclpy is not installed (pip install -e '.[ros2]')", allow_module_level=True)

RELIABLE = QoSProfile(depth=5, reliability=ReliabilityPolicy.RELIABLE)
LATCHED = QoSProfile(
    depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL
)


class Listener:
    """A node in its own Context and domain: publishes frames, records what the studio node sends."""

    def __init__(self, domain: int, node: str) -> None:
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("camera_and_listener", context=self.ctx)
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self.cv = threading.Condition()
        self.got: dict[str, list] = {
            k: [] for k in ("probability", "state", "positive", "summary", "results", "diag")
        }
        self.prefix = f"/{node}"
        n = self.node
        n.create_subscription(Float32, f"{self.prefix}/door/probability", self._keep("probability"), 50)
        n.create_subscription(String, f"{self.prefix}/door/state", self._keep("state"), LATCHED)
        n.create_subscription(Bool, f"{self.prefix}/door/positive", self._keep("positive"), LATCHED)
        n.create_subscription(String, f"{self.prefix}/summary", self._keep("summary"), LATCHED)
        n.create_subscription(DiagnosticArray, f"{self.prefix}/results", self._keep("results"), 50)
        n.create_subscription(DiagnosticArray, "/diagnostics", self._keep("diag"), 10)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        try:
            self.executor.spin()
        except Exception:  # the context shut down
            pass

    def _keep(self, key: str):
        def cb(msg) -> None:
            with self.cv:
                self.got[key].append(msg)
                self.cv.notify_all()

        return cb

    def wait(self, what: str, pred, timeout: float = WAIT):
        """Wait until pred() is true (a positive signal); fail with `what` otherwise."""
        deadline = time.monotonic() + timeout
        with self.cv:
            while not pred():
                left = deadline - time.monotonic()
                if left <= 0:
                    raise AssertionError(f"timed out waiting for {what}")
                self.cv.wait(min(left, 0.2))

    def call(self, service: str, timeout: float = WAIT):
        client = self.node.create_client(Trigger, f"{self.prefix}/{service}")
        assert client.wait_for_service(timeout_sec=timeout), f"no {service} service"
        future = client.call_async(Trigger.Request())
        deadline = time.monotonic() + timeout
        while not future.done():
            assert time.monotonic() < deadline, f"{service} did not answer"
            time.sleep(0.02)
        return future.result()

    def close(self) -> None:
        self.executor.shutdown(timeout_sec=1)
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)
        self.thread.join(timeout=5)


def stamp_of(header) -> float:
    return header.stamp.sec + header.stamp.nanosec * 1e-9


def image_msg(frame: np.ndarray, t: float, compressed: bool = False):
    import cv2

    msg = CompressedImage() if compressed else Image()
    msg.header.stamp.sec = int(t)
    msg.header.stamp.nanosec = int(round((t - int(t)) * 1e9))
    msg.header.frame_id = "head_camera"
    if compressed:
        msg.format = "png"
        msg.data = cv2.imencode(".png", frame[..., ::-1])[1].tobytes()
    else:
        h, w, _ = frame.shape
        msg.height, msg.width, msg.encoding, msg.step = h, w, "rgb8", w * 3
        msg.data = frame.tobytes()
    return msg


def send_paced(lis: Listener, pub, frames, stamps, compressed: bool = False) -> None:
    """At most HZ frames a second, each after the previous one's stamped result came back.

    The first frame is sent again when no result came for it in FIRST_RESEND s: our writer may have matched the
    node's reader before the node's reader matched our writer, and a best-effort frame sent in between is lost
    (seen under load). A first frame merely slow to be answered would be answered twice, and the stamp checks
    would say so."""
    lis.wait("the node's image subscription", lambda: pub.get_subscription_count() > 0)
    for i, (frame, t) in enumerate(zip(frames, stamps, strict=True)):
        start = time.monotonic()
        pub.publish(image_msg(frame, t, compressed))
        answered = lambda t=t: any(abs(stamp_of(m.header) - t) < 1e-6 for m in lis.got["results"])  # noqa: E731
        if i == 0:
            deadline = time.monotonic() + WAIT
            while True:
                try:
                    lis.wait(f"the result of the first frame, stamped {t}", answered, timeout=FIRST_RESEND)
                    break
                except AssertionError:
                    if time.monotonic() > deadline:
                        raise
                    pub.publish(image_msg(frame, t, compressed))
        lis.wait(f"the result of the frame stamped {t}", answered)
        time.sleep(max(0.0, 1.0 / HZ - (time.monotonic() - start)))


def values(status) -> dict[str, str]:
    return {kv.key: kv.value for kv in status.values}


@pytest.fixture
def ros2_env(tmp_path, monkeypatch):
    domain = ros_domain()  # this xdist worker's own slice (tests/workers.py)
    env = {
        "ROS_DOMAIN_ID": str(domain),
        "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST",
        "FASTRTPS_DEFAULT_PROFILES_FILE": str(PROFILE),
        "ROS_LOG_DIR": str(tmp_path / "log"),
    }
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    child = dict(os.environ, PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    return domain, child


class NodeProcess:
    def __init__(
        self, argv: list[str], env: dict[str, str], command: tuple[str, ...] = ("-m", "studio", "ros2")
    ) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, *command, *argv],
            env=env,
            cwd=REPO,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
            start_new_session=True,
        )
        self.out = ""

    def stop(self) -> int:
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
        try:
            self.out = self.proc.communicate(timeout=30)[0]
        except subprocess.TimeoutExpired:
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.out = self.proc.communicate()[0]
            return -9
        return self.proc.returncode


def test_ros2_node_one_backdated_change_latched_state_stamped_results_diagnostics(
    ros2_env, tiny_itr, tmp_path
):
    domain, env = ros2_env
    rec_path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    node = NodeProcess([str(rec_path), "--image-topic", "/cam", "--ros-args", "-r", "__node:=studio_t1"], env)
    lis = Listener(domain, "studio_t1")
    stamps = [STAMP0 + i / HZ for i in range(len(SEQ))]
    try:
        frames = fr.sequence_frames(SEQ)  # while the node starts
        assert fr.verdicts(rec_path, frames, tiny_itr) == SEQ  # the recognizer's verdict is known
        lis.wait("the node's latched summary", lambda: lis.got["summary"], timeout=120)
        pub = lis.node.create_publisher(Image, "/cam", qos_profile_sensor_data)
        send_paced(lis, pub, frames, stamps)
        lis.wait("the open state", lambda: [m.data for m in lis.got["state"]][-1:] == ["open"])
        lis.wait(
            "a /diagnostics array after the frames",
            lambda: any(
                values(s).get("frames processed") == str(len(SEQ)) for m in lis.got["diag"] for s in m.status
            ),
        )
        # a subscriber that comes late gets the latched state at once (TRANSIENT_LOCAL)
        late: list[str] = []
        lis.node.create_subscription(String, "/studio_t1/door/state", lambda m: late.append(m.data), LATCHED)
        lis.wait("the latched state on a late subscriber", lambda: late == ["open"])
    finally:
        rc = node.stop()
        lis.close()
    assert rc == 0, f"the node did not exit cleanly on SIGINT ({rc}):\n{node.out[-3000:]}"

    # one message per processed frame, carrying the image's header; its verdicts are the recognizer's
    results = sorted(lis.got["results"], key=lambda m: stamp_of(m.header))
    assert [stamp_of(m.header) for m in results] == pytest.approx(stamps, abs=1e-6)
    assert all(m.header.frame_id == "head_camera" for m in results)
    door = [values(next(s for s in m.status if s.name == "door")) for m in results]
    assert "".join(v["verdict"][0] for v in door) == SEQ
    assert [float(v["p"]) for v in door] == [m.data for m in lis.got["probability"]]
    # events: the first state, then one change and none for the flips; backdated to the first open frame
    assert [m.data for m in lis.got["state"]] == ["closed", "open"]
    assert [m.data for m in lis.got["positive"]] == [False, True]
    assert door[CHANGE + 6]["state"] == "closed" and door[-1]["state"] == "open"
    summary = json.loads(lis.got["summary"][-1].data)
    assert summary["recognizers"]["door"]["state"] == "open"
    assert summary["recognizers"]["door"]["since"] == pytest.approx(stamps[CHANGE], abs=1e-6)
    # /diagnostics: the node's frames and the recognizer's model, weights, back end and threads
    last = lis.got["diag"][-1]
    by_name = {s.name: s for s in last.status}
    frames_status = values(by_name["/studio_t1: frames"])
    assert frames_status["frames in"] == str(len(SEQ)) and frames_status["frames dropped"] == "0"
    assert float(frames_status["latency p95 ms"]) >= float(frames_status["latency median ms"]) > 0
    rec = values(by_name["/studio_t1: door"])
    doc = json.loads(rec_path.read_text())
    assert rec["weights sha256"] == doc["model"]["weights_sha256"] and rec["model"] == "tiny:itr"
    assert rec["backend"] == "torch (open_clip)" and rec["threads"] == "1" and rec["unsure rate"] == "0.000"
    assert by_name["/studio_t1: door"].level == b"\x00"


def test_ros2_reload_swaps_a_recognizer_refuses_a_bad_file_and_resets(ros2_env, tiny_itr, tmp_path):
    domain, env = ros2_env
    rec_path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    swapped = fr.build_recognizer(tiny_itr, tmp_path / "swapped.json", name_states=("closed", "open"))
    params = tmp_path / "params.yaml"
    params.write_text(
        "/studio_t2:\n  ros__parameters:\n    min_dwell: 0.25\n    image_topic: /cam/compressed\n    reliable: true\n"
    )
    node = NodeProcess(
        [str(rec_path), "--ros-args", "-r", "__node:=studio_t2", "--params-file", str(params)], env
    )
    lis = Listener(domain, "studio_t2")
    open_frame = fr.door_frame(True, 7)
    t = [STAMP0]

    def verdict_of_next_frame() -> str:
        t[0] += 1.0 / HZ
        send_paced(lis, pub, [open_frame], [t[0]], compressed=True)
        msg = next(m for m in lis.got["results"] if abs(stamp_of(m.header) - t[0]) < 1e-6)
        return values(msg.status[0])["verdict"]

    def door_diag():
        for m in reversed(lis.got["diag"]):
            for s in m.status:
                if s.name == "/studio_t2: door":
                    return s
        return None

    try:
        lis.wait("the node's latched summary", lambda: lis.got["summary"], timeout=120)
        settings = json.loads(lis.got["summary"][-1].data)["recognizers"]["door"]["settings"]
        assert settings["min_dwell_s"] == 0.25  # from the params file
        # reliable: true in the params file: a RELIABLE subscription, which a BEST_EFFORT camera could not feed
        pub = lis.node.create_publisher(CompressedImage, "/cam/compressed", RELIABLE)
        assert verdict_of_next_frame() == "open"

        # a bad file: refused, shown as ERROR, and the old recognizer still answers
        good = rec_path.read_bytes()
        rec_path.write_text('{"schema_version": 3, "kind": "itr"')
        answer = lis.call("reload")
        assert not answer.success and "door: refused, the old recognizer keeps running" in answer.message
        lis.wait(
            "door's ERROR on /diagnostics", lambda: (d := door_diag()) is not None and d.level == b"\x02"
        )
        assert "still running the old recognizer" in door_diag().message
        node_status = next(s for s in lis.got["diag"][-1].status if s.name == "/studio_t2: frames")
        assert values(node_status)["image subscription"] == "CompressedImage, RELIABLE depth 5"
        assert verdict_of_next_frame() == "open"

        # the same content again: nothing to swap, the error is gone
        rec_path.write_bytes(good)
        answer = lis.call("reload")
        assert answer.success and answer.message == "door: unchanged"

        # a new recognizer (its states the other way round) written over the file: reloaded on the change
        new_sha = __import__("hashlib").sha256(swapped.read_bytes()).hexdigest()
        tmp = rec_path.with_suffix(".tmp")
        shutil.copy(swapped, tmp)
        os.replace(tmp, rec_path)
        lis.wait(
            "the reload on the file change",
            lambda: (
                (d := door_diag()) is not None and values(d)["file sha256"] == new_sha and d.level == b"\x00"
            ),
        )
        assert [verdict_of_next_frame() for _ in range(6)] == ["closed"] * 6
        lis.wait(
            "the swapped recognizer's state", lambda: [m.data for m in lis.got["state"]][-1:] == ["closed"]
        )

        # reset: the tracked state is forgotten
        assert lis.call("reset").success
        lis.wait(
            "a summary with no state",
            lambda: json.loads(lis.got["summary"][-1].data)["recognizers"]["door"]["state"] is None,
        )
    finally:
        rc = node.stop()
        lis.close()
    assert rc == 0, node.out[-3000:]


#: `studio ros2` as on a robot with the `[onnx,ros2]` install only: importing any of BLOCKED raises ImportError
#: (a meta-path finder in place before studio is imported); on exit, which of them are in sys.modules
LIGHT_NODE = r"""
import json, sys

BLOCKED = ("torch", "torchvision", "open_clip", "transformers", "viser", "deap", "diskcache", "sklearn")


class Blocker:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is blocked: the light ROS 2 node must not need it")
        return None


sys.meta_path.insert(0, Blocker())
try:
    import torch  # noqa: F401
except ImportError:
    pass
else:
    raise SystemExit("the blocker failed for torch")
from studio.cli import main

try:
    rc = main(["ros2", *sys.argv[1:]])
finally:
    loaded = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    print("MODULES " + json.dumps(loaded), flush=True)
sys.exit(rc)
"""


def onnx_door_recognizer(scorer, path: Path, frames: list[np.ndarray]) -> Path:
    """The door recognizer in the order ONNX needs, its tower written beside it as `studio export --onnx` does
    (attach_beside), and a calibration planted so p on these frames lies inside (0.1, 0.9): a p that is not 0 or 1
    can tell two back ends apart."""
    from studio import decision as dec
    from studio import recognizer as rec
    from studio.augment import RESIZE_FIRST
    from studio.runtime import Recognizer
    from studio.tuning.onnx_checks import attach_beside

    doc = json.loads(fr.build_recognizer(scorer, path).read_text())
    doc["preprocess"] = scorer.preprocess_contract(RESIZE_FIRST)
    rec.save(attach_beside(doc, scorer, path), path)
    margins = [p.margin for p in Recognizer.load(path, backend="onnx").predict_batch(frames)]
    doc = json.loads(path.read_text())
    doc["calibration"] = dec.Calibration(2.0 / max(abs(m) for m in margins), n=20).to_json()
    return rec.save(doc, path)


def test_ros2_node_runs_from_the_light_install_without_torch(ros2_env, tiny_itr, tmp_path):
    """Issue 20's light install: the node in a child where torch, open_clip, transformers and the studio-only
    extras cannot be imported, on the ONNX tower; its stamped p is the in-process ONNX recognizer's."""
    from studio.runtime import Recognizer

    domain, env = ros2_env
    frames = [fr.door_frame(i % 2 == 0, 300 + i) for i in range(4)]
    rec_path = onnx_door_recognizer(tiny_itr, tmp_path / "door.json", frames)
    # RELIABLE both ends: a BEST_EFFORT frame sent as soon as the camera sees the node's subscription is lost
    # when the node has not yet matched the camera (seen under load), and the test would wait on it in vain
    ros = ["--ros-args", "-r", "__node:=studio_t3", "-p", "reliable:=true"]
    argv = [str(rec_path), "--backend", "onnx", "--image-topic", "/cam", *ros]
    node = NodeProcess(argv, env, command=("-c", LIGHT_NODE))
    lis = Listener(domain, "studio_t3")
    stamps = [STAMP0 + 0.5 + i / HZ for i in range(len(frames))]
    try:
        want = [Recognizer.load(rec_path, backend="onnx").predict(f) for f in frames]  # while the node starts
        assert all(0.1 < w.p < 0.9 for w in want) and [w.label for w in want] == [1, -1, 1, -1]  # open, shut
        # a node that cannot start without torch exits: its output is shown below, not a 120 s wait
        lis.wait(
            "the node's latched summary", lambda: lis.got["summary"] or node.proc.poll() is not None, 120
        )
        if node.proc.poll() is None:
            pub = lis.node.create_publisher(Image, "/cam", RELIABLE)
            send_paced(lis, pub, frames, stamps)
            lis.wait(
                "door's status on /diagnostics",
                lambda: any(s.name == "/studio_t3: door" for m in lis.got["diag"] for s in m.status),
            )
    finally:
        rc = node.stop()
        lis.close()
        print(node.out[-3000:])  # pytest shows it when the test fails, a time-out included
    assert rc == 0, f"the light node did not exit cleanly on SIGINT ({rc}):\n{node.out[-3000:]}"
    modules = [ln for ln in node.out.splitlines() if ln.startswith("MODULES ")]
    assert modules and json.loads(modules[-1][len("MODULES ") :]) == [], node.out[-3000:]

    results = sorted(lis.got["results"], key=lambda m: stamp_of(m.header))
    assert [stamp_of(m.header) for m in results] == pytest.approx(stamps, abs=1e-6)
    door = [values(next(s for s in m.status if s.name == "door")) for m in results]
    assert [float(v["p"]) for v in door] == pytest.approx([w.p for w in want], abs=1e-5)
    assert [float(v["score"]) for v in door] == pytest.approx([w.score for w in want], abs=1e-5)
    assert all(v["calibrated"] == "true" and v["unsure"] == "false" for v in door)
    status = next(s for m in lis.got["diag"] for s in m.status if s.name == "/studio_t3: door")
    assert values(status)["backend"] == "onnx"


def frames_status(lis: Listener, node: str, pred=lambda s: True):
    """The newest `<node>: frames` status on /diagnostics that satisfies pred (None: none yet)."""
    for m in reversed(lis.got["diag"]):
        for s in m.status:
            if s.name == f"/{node}: frames" and pred(s):
                return s
    return None


def test_ros2_compressed_by_remap_a_camera_gone_and_back_and_frames_lost_in_transport(
    ros2_env, tiny_itr, tmp_path
):
    """Issue 29: `-r image:=…/compressed` on the node's own `image` subscribes as a CompressedImage (the type is
    read from the resolved name); the camera's publisher destroyed and made again is read again; frames missing
    from the stamps (the camera's 1/15 s) are counted as lost in transport."""
    domain, env = ros2_env
    rec_path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    topic = "/cam/image_raw/compressed"
    node = NodeProcess([str(rec_path), "--ros-args", "-r", "__node:=studio_t4", "-r", f"image:={topic}"], env)
    lis = Listener(domain, "studio_t4")
    seq = "cccccccooo" + "ooocc"
    # frames 0–9, then three never sent (lost on the way), then 5 from a camera started again
    index = list(range(10)) + list(range(13, 18))
    stamps = [STAMP0 + i / HZ for i in index]
    try:
        frames = fr.sequence_frames(seq)
        assert fr.verdicts(rec_path, frames, tiny_itr) == seq
        lis.wait("the node's latched summary", lambda: lis.got["summary"], timeout=120)
        pub = lis.node.create_publisher(CompressedImage, topic, qos_profile_sensor_data)
        send_paced(lis, pub, frames[:10], stamps[:10], compressed=True)
        lis.node.destroy_publisher(pub)  # the camera driver exits ...
        lis.wait(
            "the node to see the camera gone",
            lambda: lis.node.count_subscribers(topic) == 1 and lis.node.count_publishers(topic) == 0,
        )
        pub = lis.node.create_publisher(CompressedImage, topic, qos_profile_sensor_data)  # ... and is back
        send_paced(lis, pub, frames[10:], stamps[10:], compressed=True)
        lis.wait(
            "a /diagnostics array counting every frame",
            lambda: (
                frames_status(lis, "studio_t4", lambda s: values(s)["frames processed"] == "15") is not None
            ),
        )
        status = frames_status(lis, "studio_t4", lambda s: values(s)["frames processed"] == "15")
    finally:
        rc = node.stop()
        lis.close()
    assert rc == 0, node.out[-3000:]
    v = values(status)
    assert v["image topic"] == topic and v["image subscription"] == "CompressedImage, sensor-data QoS"
    assert v["frames lost in transport (stamp gaps)"] == "3" and v["frames dropped"] == "0"
    assert v["frames lost in transport (middleware)"] == "0"
    assert status.level == b"\x00" and status.message == "receiving (lost in transport: 3)"
    results = sorted(lis.got["results"], key=lambda m: stamp_of(m.header))
    assert [stamp_of(m.header) for m in results] == pytest.approx(stamps, abs=1e-6)
    assert "".join(values(m.status[0])["verdict"][0] for m in results) == seq


#: a camera in a process of its own with Fast DDS's defaults: 200 raw 640×480 frames back to back, best effort
BURST = r"""
import sys, time
import rclpy
from rclpy.qos import qos_profile_sensor_data
from sensor_msgs.msg import Image
rclpy.init()
node = rclpy.create_node("burst_camera")
pub = node.create_publisher(Image, sys.argv[1], qos_profile_sensor_data)
while pub.get_subscription_count() == 0:
    time.sleep(0.05)
msg = Image(height=480, width=640, encoding="rgb8", step=640 * 3)
msg.data = bytes(range(256)) * (640 * 480 * 3 // 256)
for i in range(200):
    msg.header.stamp.sec, msg.header.stamp.nanosec = 300 + i // 30, (i % 30) * 33_333_333
    pub.publish(msg)
node.destroy_node()
rclpy.shutdown()
"""


def test_ros2_frames_the_middleware_loses_are_counted_from_its_message_lost_event(
    ros2_env, tiny_itr, tmp_path
):
    """Issue 29 point 2: raw 640×480 frames without the shipped profile (Fast DDS's 512 KB shared-memory segment
    cannot hold one: they go as UDP fragments) burst at the node by a camera in another process: the socket
    overflows, Fast DDS sees the sequence numbers jump and raises the subscription's message-lost event, and
    /diagnostics counts them as lost in transport (middleware) — apart from the frames the node dropped itself."""
    domain, env = ros2_env
    env = {k: v for k, v in env.items() if k != "FASTRTPS_DEFAULT_PROFILES_FILE"}
    rec_path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    topic = "/burst/image_raw"
    node = NodeProcess(
        [str(rec_path), "--image-topic", topic, "--ros-args", "-r", "__node:=studio_lost"], env
    )
    lis = Listener(domain, "studio_lost")
    lost = lambda s: values(s)["frames lost in transport (middleware)"] != "0"  # noqa: E731
    try:
        lis.wait("the node's latched summary", lambda: lis.got["summary"], timeout=120)
        cam = subprocess.run(
            [sys.executable, "-c", BURST, topic], env=env, capture_output=True, text=True, timeout=300
        )
        assert cam.returncode == 0, cam.stderr[-3000:]
        lis.wait(
            "/diagnostics counting a lost frame", lambda: frames_status(lis, "studio_lost", lost) is not None
        )
        status = frames_status(lis, "studio_lost", lost)
    finally:
        rc = node.stop()
        lis.close()
    assert rc == 0, node.out[-3000:]
    v = values(status)
    middleware = int(v["frames lost in transport (middleware)"])
    assert 0 < middleware <= 200 - int(v["frames in"])  # a frame lost never reached the node


def depth_msg(t: float):
    msg = Image()
    msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), int(round((t - int(t)) * 1e9))
    msg.height, msg.width, msg.encoding, msg.step = 48, 64, "16UC1", 128
    msg.data = bytes(48 * 128)
    return msg


def set_parameter(lis: Listener, node: str, name: str, value):
    from rcl_interfaces.srv import SetParameters
    from rclpy.parameter import Parameter

    client = lis.node.create_client(SetParameters, f"/{node}/set_parameters")
    assert client.wait_for_service(timeout_sec=WAIT), "no set_parameters service"
    future = client.call_async(
        SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()])
    )
    deadline = time.monotonic() + WAIT
    while not future.done():
        assert time.monotonic() < deadline, "set_parameters did not answer"
        time.sleep(0.02)
    return future.result().results[0]


def test_ros2_a_window_of_failing_frames_is_an_error_and_unknown_live_tracking_and_reset(
    ros2_env, tiny_itr, tmp_path
):
    """Issue 29: after good frames, a camera that sends only depth frames turns /diagnostics ERROR (the reason
    counted by kind, one log line for all of them) and the latched state `unknown`; min_dwell changes at run time
    with the file's checks; ~/reset leaves `unknown` latched for a subscriber that comes late."""
    domain, env = ros2_env
    rec_path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    ros = ["--ros-args", "-r", "__node:=studio_t5", "-p", "health_window:=1.0", "-p", "reliable:=true"]
    node = NodeProcess([str(rec_path), "--image-topic", "/cam", *ros], env)
    lis = Listener(domain, "studio_t5")
    t = [STAMP0]

    def send(seq: str) -> None:
        frames = fr.sequence_frames(seq)
        stamps = [t[0] + (i + 1) / HZ for i in range(len(seq))]
        t[0] = stamps[-1]
        send_paced(lis, pub, frames, stamps)

    def latest_state() -> str | None:
        return lis.got["state"][-1].data if lis.got["state"] else None

    try:
        lis.wait("the node's latched summary", lambda: lis.got["summary"], timeout=120)
        pub = lis.node.create_publisher(Image, "/cam", RELIABLE)
        send("c" * 12)
        lis.wait("the closed state", lambda: latest_state() == "closed")
        # the camera now sends its depth stream: no frame can be answered
        deadline, sent = time.monotonic() + WAIT, 0
        while not (
            latest_state() == "unknown"
            and frames_status(lis, "studio_t5", lambda s: s.level == b"\x02") is not None
        ):
            assert time.monotonic() < deadline, "no ERROR and unknown state after a window of depth frames"
            t[0] += 1 / HZ
            pub.publish(depth_msg(t[0]))
            sent += 1
            time.sleep(1 / HZ)
        error = frames_status(lis, "studio_t5", lambda s: s.level == b"\x02")
        assert (
            "every frame of the last 1 s failed" in error.message and "this is a depth image" in error.message
        )
        assert values(error)["failed in the last 1 s"].endswith("× encoding 16UC1")

        # live tracking: a good value applies at once, a bad one is refused with the file's reason
        answer = set_parameter(lis, "studio_t5", "min_dwell", 0.25)
        assert answer.successful, answer.reason
        lis.wait(
            "the summary with the new min_dwell",
            lambda: (
                json.loads(lis.got["summary"][-1].data)["recognizers"]["door"]["settings"]["min_dwell_s"]
                == 0.25
            ),
        )
        answer = set_parameter(lis, "studio_t5", "p_high", 0.3)
        assert not answer.successful and "p_high must lie in [0.5, 1]" in answer.reason
        assert not set_parameter(lis, "studio_t5", "threads", 4).successful  # read-only

        send("o" * 8)  # 8 frames, 0.47 s: past the new dwell (0.25 s), not the file's (0.5 s)
        lis.wait("the open state", lambda: latest_state() == "open")
        assert lis.call("reset").success
        late: list[str] = []
        lis.node.create_subscription(String, "/studio_t5/door/state", lambda m: late.append(m.data), LATCHED)
        lis.wait("unknown latched for a late subscriber", lambda: late == ["unknown"])
    finally:
        rc = node.stop()
        lis.close()
    assert rc == 0, node.out[-3000:]
    assert [m.data for m in lis.got["state"]] == ["closed", "unknown", "open", "unknown"]
    skipped = [ln for ln in node.out.splitlines() if "frame on /cam skipped" in ln]
    assert 1 <= len(skipped) < sent and "this is a depth image" in skipped[0], node.out[-3000:]


def test_ros2_reads_the_type_the_publisher_offers_and_warns_while_there_is_none(ros2_env, tiny_itr, tmp_path):
    """Issue 29: a topic whose name says nothing (/cam/jpeg) with image_type auto: while no publisher has
    appeared, one WARN names the topic and the type expected (on /rosout); a camera that then publishes
    CompressedImage there is read as one (the subscription made again from the graph's type)."""
    from rcl_interfaces.msg import Log

    domain, env = ros2_env
    rec_path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    node = NodeProcess(
        [str(rec_path), "--image-topic", "/cam/jpeg", "--ros-args", "-r", "__node:=studio_t6"], env
    )
    lis = Listener(domain, "studio_t6")
    from std_msgs.msg import Float32MultiArray

    logs: list[str] = []
    lis.node.create_subscription(Log, "/rosout", lambda m: logs.append(m.msg), 100)
    probs: list = []
    lis.node.create_subscription(
        Float32MultiArray,
        "/studio_t6/door/probabilities",
        lambda m: probs.append(([d.label for d in m.layout.dim], list(m.data))),
        RELIABLE,
    )
    seq = "ccoo"
    try:
        frames = fr.sequence_frames(seq)
        lis.wait("the node's latched summary", lambda: lis.got["summary"], timeout=120)
        lis.wait("the WARN about no publisher", lambda: any("no publisher on /cam/jpeg" in m for m in logs))
        warn = next(m for m in logs if "no publisher on /cam/jpeg" in m)
        assert "sensor_msgs/msg/Image" in warn
        pub = lis.node.create_publisher(CompressedImage, "/cam/jpeg", qos_profile_sensor_data)
        stamps = [STAMP0 + i / HZ for i in range(len(seq))]
        send_paced(lis, pub, frames, stamps, compressed=True)
        lis.wait("one probabilities message per frame", lambda: len(probs) == len(seq))
    finally:
        rc = node.stop()
        lis.close()
    assert rc == 0, node.out[-3000:]
    assert any("subscribing as compressed" in m for m in logs), logs
    # one p per state, the layout naming the states (uncalibrated: 1 / 0 from the label)
    assert probs == [(["open", "closed"], [0.0, 1.0])] * 2 + [(["open", "closed"], [1.0, 0.0])] * 2
    results = sorted(lis.got["results"], key=lambda m: stamp_of(m.header))
    assert "".join(values(m.status[0])["verdict"][0] for m in results) == seq


def test_ros2_node_answers_a_k3_recognizer_state_and_per_state_probabilities(ros2_env, tiny_itr, tmp_path):
    """Issue 27 point 6: a K = 3 recognizer (the red / yellow / green golden) behind the ROS 2 node: the latched
    `~NAME/state` is one of its three states, `~NAME/probabilities` carries one p per state, its layout's labels
    naming the states in order, summing to 1 and equal to the in-process `Recognizer.predict` probs; ~results
    carries the same per-state p's."""
    from std_msgs.msg import Float32MultiArray

    from studio.runtime import Recognizer
    from tests import test_golden as itr_golden

    domain, env = ros2_env
    rec_path = tmp_path / "light.json"
    shutil.copyfile(REPO / "tests" / "golden" / "tiny-itr-light-k3.json", rec_path)
    images = itr_golden.images()
    # yellow (0.84), one unsure frame (red 0.49 / yellow 0.34), then red (0.76): each run longer than the dwell
    names = ["frame-0"] * 12 + ["frame-1"] + ["frame-5"] * 12
    frames = [images[n] for n in names]
    node = NodeProcess([str(rec_path), "--image-topic", "/cam", "--ros-args", "-r", "__node:=studio_k3"], env)
    lis = Listener(domain, "studio_k3")
    probs: list = []
    states: list[str] = []
    lis.node.create_subscription(
        Float32MultiArray,
        "/studio_k3/light/probabilities",
        lambda m: probs.append(
            ([d.label for d in m.layout.dim], [d.size for d in m.layout.dim], list(m.data))
        ),
        RELIABLE,
    )
    lis.node.create_subscription(String, "/studio_k3/light/state", lambda m: states.append(m.data), LATCHED)
    stamps = [STAMP0 + i / HZ for i in range(len(frames))]
    try:
        rec = Recognizer.load(rec_path, scorer=tiny_itr)  # while the node starts
        want = [rec.predict(f) for f in frames]
        assert rec.states == ("red", "yellow", "green")
        assert [w.state for w in want] == ["yellow"] * 12 + ["unsure"] + ["red"] * 12  # what the frames are
        lis.wait("the node's latched summary", lambda: lis.got["summary"], timeout=120)
        pub = lis.node.create_publisher(Image, "/cam", qos_profile_sensor_data)
        send_paced(lis, pub, frames, stamps)
        lis.wait("one probabilities message per frame", lambda: len(probs) == len(frames))
        lis.wait("the red state", lambda: states[-1:] == ["red"])
    finally:
        rc = node.stop()
        lis.close()
    assert rc == 0, f"the node did not exit cleanly on SIGINT ({rc}):\n{node.out[-3000:]}"
    # the tracked state: one of the three, first yellow then red (the unsure frame flips nothing)
    assert states == ["yellow", "red"]
    assert set(states) <= set(rec.states)
    # one p per state, the layout naming the states in the recognizer's order, summing to 1, the in-process probs
    for (labels, sizes, data), w in zip(probs, want, strict=True):
        assert labels == ["red", "yellow", "green"] and sizes == [1, 1, 1]
        assert sum(data) == pytest.approx(1.0, abs=1e-5)
        assert data == pytest.approx([w.probs[s] for s in labels], abs=1e-5)
    # ~results: the image's stamps, the verdicts and the same per-state p's
    results = sorted(lis.got["results"], key=lambda m: stamp_of(m.header))
    assert [stamp_of(m.header) for m in results] == pytest.approx(stamps, abs=1e-6)
    light = [values(next(s for s in m.status if s.name == "light")) for m in results]
    assert [v["verdict"] for v in light] == [w.state for w in want]
    assert [v["says"] for v in light] == [w.verdict for w in want]  # "unsure: red or yellow"
    assert light[12]["says"] == "unsure: red or yellow"
    for v, w in zip(light, want, strict=True):
        assert [float(v[f"p[{s}]"]) for s in rec.states] == pytest.approx(
            [w.probs[s] for s in rec.states], abs=1e-6
        )


def test_ros2_node_publishes_a_continuous_recognizers_progress_and_latched_events(
    ros2_env, tiny_itr, tmp_path
):
    """Issue 28 point 3: a continuous recognizer (the door-opening golden) behind the ROS 2 node:
    `~NAME/progress` every frame (the in-process ProgressTracker's values on the same stamps), the events started
    / halfway / done on the latched `~NAME/event` (a late subscriber gets `done`), `~results` carrying progress
    with the image's stamps and frame_id, and its status on /diagnostics."""
    from studio.runtime import Recognizer
    from studio.runtime.progress import ProgressTracker
    from tests import test_golden as itr_golden

    domain, env = ros2_env
    rec_path = tmp_path / "opening.json"
    shutil.copyfile(REPO / "tests" / "golden" / "tiny-itr-door-continuous.json", rec_path)
    im = itr_golden.images()
    frames = [im["frame-4"]] * 5 + [im["frame-2"]] * 8  # closed (progress 0), then open (1)
    node = NodeProcess([str(rec_path), "--image-topic", "/cam", "--ros-args", "-r", "__node:=studio_c"], env)
    lis = Listener(domain, "studio_c")
    progress: list[float] = []
    events: list[str] = []
    lis.node.create_subscription(Float32, "/studio_c/opening/progress", lambda m: progress.append(m.data), 50)
    lis.node.create_subscription(String, "/studio_c/opening/event", lambda m: events.append(m.data), LATCHED)
    stamps = [STAMP0 + i / HZ for i in range(len(frames))]
    try:
        rec = Recognizer.load(rec_path, scorer=tiny_itr)  # while the node starts
        tracker = ProgressTracker.for_recognizer(rec)
        want = [
            tracker.update(t, rec.predict(f).level, i)
            for i, (f, t) in enumerate(zip(frames, stamps, strict=True))
        ]
        lis.wait("the node's latched summary", lambda: lis.got["summary"], timeout=120)
        pub = lis.node.create_publisher(Image, "/cam", qos_profile_sensor_data)
        send_paced(lis, pub, frames, stamps)
        lis.wait("one progress message per frame", lambda: len(progress) == len(frames))
        lis.wait("the done event", lambda: events[-1:] == ["done"])
        lis.wait(
            "opening's status on /diagnostics",
            lambda: any(s.name == "/studio_c: opening" for m in lis.got["diag"] for s in m.status),
        )
        late: list[str] = []
        lis.node.create_subscription(
            String, "/studio_c/opening/event", lambda m: late.append(m.data), LATCHED
        )
        lis.wait("the latched event on a late subscriber", lambda: late == ["done"])
    finally:
        rc = node.stop()
        lis.close()
    assert rc == 0, f"the node did not exit cleanly on SIGINT ({rc}):\n{node.out[-3000:]}"
    assert progress == pytest.approx([w.progress for w in want], abs=1e-6)
    assert progress[0] == 0.0 and progress[-1] > 0.9
    # the latched event: each frame's last (depth 1); every event is on ~results
    assert events == [w.events[-1].name for w in want if w.events] and events[-1] == "done"
    assert [e.name for w in want for e in w.events] == ["started", "halfway", "done"]
    results = sorted(lis.got["results"], key=lambda m: stamp_of(m.header))
    assert [stamp_of(m.header) for m in results] == pytest.approx(stamps, abs=1e-6)
    assert all(m.header.frame_id == "head_camera" for m in results)
    opening = [values(next(s for s in m.status if s.name == "opening")) for m in results]
    assert [float(v["progress"]) for v in opening] == pytest.approx([w.progress for w in want], abs=1e-6)
    fired = [(v["frame"], v["events"]) for v in opening if v["events"]]
    assert [e.split("@")[0] for _, ev in fired for e in ev.split(",")] == ["started", "halfway", "done"]
    summary = json.loads(lis.got["summary"][-1].data)["recognizers"]["opening"]
    assert summary["last_event"] == "done" and summary["progress"] == pytest.approx(want[-1].progress)
