"""The ROS nodes end to end at 30 Hz: ROS 1 and ROS 2 on the same 640×480 rgb8 frames, one host, in one run.

For each ROS version a real node (`studio ros1` against a roscore on a free port, `studio ros2` on a ROS_DOMAIN_ID
of its own with the shipped Fast DDS profile and localhost discovery) and a driver process: the driver publishes the
frames at HZ by its clock (as a camera does: it never waits for the node), each stamped with the wall clock at
publish, and times each `~results` message (which carries the image's header) on arrival: publish → result. The
node's own counters come from its /diagnostics: frames it dropped itself (its one-frame mailbox, a frame replaced
while the previous was predicted) and frames lost in transport (stamp gaps; ROS 2's message-lost event). The ONNX
tower, one thread, as a robot runs it; `bare` is `predict` back to back in one process on the same frames.

`python -m studio.bench.node_ros [--seconds S] [--hz HZ]` (studio.bench.node prints it after its own table with
`--ros`). ROS 1 needs Debian's ros-core / python3-rospy, ROS 2 the `[ros2]` extra; a version that is not
installed is reported as such. tiny:itr has random weights: only the costs mean anything.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import xmlrpc.client
from pathlib import Path

HZ = 30.0
W, H = 640, 480
TOPIC = "/bench_cam"
NODE = "bench_studio"
DOMAIN = "42"

#: the driver, for either ROS version: `ros` picks the client library; prints RESULT json
DRIVER = r"""
import json, sys, time
job = json.loads(sys.argv[1])
import numpy as np
if job["ros"] == 1:
    from studio.cli.ros1_cmd import import_rospy
    import_rospy()
    import rospy
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    rospy.init_node("bench_driver", disable_signals=True)
    def sub(t, cls, cb, depth):
        return rospy.Subscriber(t, cls, cb, queue_size=depth)
    pub = rospy.Publisher(job["topic"], Image, queue_size=1)
    def stamp(msg, t):
        msg.header.stamp = rospy.Time.from_sec(t)
    def sec(h):
        return h.stamp.to_sec()
    def matched():
        return pub.get_num_connections() > 0
    def close():
        rospy.signal_shutdown("bench done")
else:
    import threading
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
    from diagnostic_msgs.msg import DiagnosticArray
    from sensor_msgs.msg import Image
    from std_msgs.msg import String
    rclpy.init()
    n2 = rclpy.create_node("bench_driver")
    latched = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL)
    def sub(t, cls, cb, depth):
        qos = latched if t.endswith("summary") else QoSProfile(depth=depth, reliability=ReliabilityPolicy.RELIABLE)
        return n2.create_subscription(cls, t, cb, qos)
    pub = n2.create_publisher(Image, job["topic"], qos_profile_sensor_data)
    def stamp(msg, t):
        msg.header.stamp.sec, msg.header.stamp.nanosec = int(t), int((t - int(t)) * 1e9)
    def sec(h):
        return h.stamp.sec + h.stamp.nanosec * 1e-9
    def matched():
        return pub.get_subscription_count() > 0
    ex = SingleThreadedExecutor()
    ex.add_node(n2)
    # our own loop, stopped and joined before rclpy shuts down: a daemon thread left in rcl's wait when the
    # interpreter finalizes is ended by pthread_exit through pybind11's noexcept frames, and that is
    # std::terminate ("terminate called without an active exception", exit 134) after the RESULT line
    stop = threading.Event()
    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)
    spinner = threading.Thread(target=spin)
    spinner.start()
    def close():
        stop.set()
        spinner.join()
        ex.shutdown()
        n2.destroy_node()
        rclpy.shutdown()

def main():
    node = job["node"]
    lat, diag, ready = [], [], []
    sub(f"/{node}/results", DiagnosticArray, lambda m: lat.append(time.time() - sec(m.header)), 100)
    sub("/diagnostics", DiagnosticArray, lambda m: diag.append(
        {s.name: {kv.key: kv.value for kv in s.values} for s in m.status}), 10)
    sub(f"/{node}/summary", String, lambda m: ready.append(1), 1)
    deadline = time.time() + 180
    while not (ready and matched()):
        if time.time() > deadline:
            raise SystemExit("the node never came up")
        time.sleep(0.05)
    time.sleep(1.0)  # discovery settles (ROS 2: the node's reader matches ours)
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:job["h"], 0:job["w"]]
    base = np.stack([x / job["w"], y / job["h"], (x + y) / (job["w"] + job["h"])], axis=-1) * 200
    msgs = []
    for i in range(30):
        f = np.clip(base + rng.normal(0, 20, base.shape), 0, 255).astype(np.uint8)
        m = Image()
        m.height, m.width, m.encoding, m.step = job["h"], job["w"], "rgb8", job["w"] * 3
        m.data = f.tobytes()
        m.header.frame_id = "camera"
        msgs.append(m)
    n = int(job["seconds"] * job["hz"])
    start = time.monotonic()
    for i in range(n):
        time.sleep(max(0.0, start + i / job["hz"] - time.monotonic()))
        m = msgs[i % len(msgs)]
        stamp(m, time.time())
        pub.publish(m)
    end = time.time() + 5
    while len(lat) < n and time.time() < end:
        time.sleep(0.05)
    want = f"/{node}: frames"
    last = len(diag)
    end = time.time() + 5
    while len(diag) <= last + 1 and time.time() < end:  # a /diagnostics after the last result
        time.sleep(0.05)
    frames = next((d[want] for d in reversed(diag) if want in d), {})
    print("RESULT " + json.dumps({"sent": n, "latency_s": lat, "frames": frames}), flush=True)
try:
    main()
finally:
    close()
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _percentile(xs: list[float], q: float) -> float:
    if not xs:
        return float("nan")
    xs = sorted(xs)
    pos = (len(xs) - 1) * q / 100
    lo = int(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


def _stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGINT)
    try:
        proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.communicate()


def _repo_profile() -> str:
    from studio.cli.ros2_cmd import shipped_file

    return str(shipped_file("fastdds_large_frames.xml"))


def run_version(ros: int, recognizer: Path, seconds: float, hz: float, tmp: Path) -> dict:
    """One ROS version: its node and the driver; the driver's RESULT (or {'skipped': why})."""
    env = dict(os.environ, ROS_LOG_DIR=str(tmp / f"log{ros}"), ROS_HOME=str(tmp))
    here = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = here + os.pathsep + env.get("PYTHONPATH", "")
    procs: list[subprocess.Popen] = []
    if ros == 1:
        if shutil.which("roscore") is None or not Path("/usr/lib/python3/dist-packages/rospy").is_dir():
            return {"skipped": "ROS 1 is not installed"}
        env.update(ROS_MASTER_URI=f"http://127.0.0.1:{_free_port()}", ROS_HOSTNAME="127.0.0.1")
        core = subprocess.Popen(
            ["roscore", "-p", env["ROS_MASTER_URI"].rsplit(":", 1)[1]],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        procs.append(core)
        master = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"])
        deadline = time.time() + 60
        while True:
            try:
                master.getSystemState("/bench")
                break
            except OSError:
                if time.time() > deadline:
                    _stop(core)
                    return {"skipped": "roscore did not start"}
                time.sleep(0.2)
        argv = ["ros1", str(recognizer), "--name", NODE]
    else:
        try:
            import rclpy  # noqa: F401
        except ImportError:
            return {"skipped": "rclpy is not installed (the [ros2] extra)"}
        env.update(
            ROS_DOMAIN_ID=DOMAIN,
            ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
            FASTRTPS_DEFAULT_PROFILES_FILE=_repo_profile(),
        )
        argv = ["ros2", str(recognizer), "--ros-args", "-r", f"__node:={NODE}"]
    common = ["--backend", "onnx", "--threads", "1", "--image-topic", TOPIC]
    if ros == 1:
        argv[2:2] = common
    else:
        argv[2:2] = common
    node = subprocess.Popen(
        [sys.executable, "-m", "studio", *argv],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    procs.append(node)
    try:
        job = {"ros": ros, "node": NODE, "topic": TOPIC, "seconds": seconds, "hz": hz, "w": W, "h": H}
        drv = subprocess.run(
            [sys.executable, "-c", DRIVER, json.dumps(job)],
            env=env,
            capture_output=True,
            text=True,
            timeout=300 + seconds,
        )
    finally:
        for p in reversed(procs):
            _stop(p)
    line = [x for x in drv.stdout.splitlines() if x.startswith("RESULT ")]
    if drv.returncode or not line:
        return {"skipped": f"the driver failed: {drv.stderr.strip().splitlines()[-1:]}"}
    return json.loads(line[-1][7:])


def build_recognizer(folder: Path) -> Path:
    """tiny:itr in the resize-then-shift order, with its ONNX tower beside it (needs torch and onnx); the
    bench of studio.bench.node uses it too."""
    from studio import recognizer as rec
    from studio.augment import RESIZE_FIRST
    from studio.bench.recognizers import all_door_document
    from studio.models import create_scorer
    from studio.tuning.onnx_checks import attach_beside

    scorer = create_scorer("tiny:itr", device="cpu")
    doc, _ = all_door_document(
        scorer, ["{, the photo of} {, a, the} [open, closed] door"], order=RESIZE_FIRST
    )
    path = folder / "bench-node.json"
    return rec.save(attach_beside(doc, scorer, path), path)


def bare(recognizer: Path) -> float:
    """predict back to back, ONNX, one thread: ms of wall time per frame."""
    import warnings

    import numpy as np

    from studio.runtime import RandomWeightsWarning, Recognizer

    warnings.simplefilter("ignore", RandomWeightsWarning)
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 255, (H, W, 3), dtype=np.uint8) for _ in range(30)]
    rec = Recognizer.load(recognizer, backend="onnx", threads=1)
    for f in frames[:10]:
        rec.predict(f)
    t0 = time.perf_counter()
    for f in frames:
        rec.predict(f)
    return 1000 * (time.perf_counter() - t0) / len(frames)


def table(seconds: float, hz: float) -> list[str]:
    lines = [
        f"node end to end: {W}×{H} rgb8 at {hz:g} Hz for {seconds:g} s, one host, ONNX tower, 1 thread, "
        f"{os.cpu_count()} CPUs (publish → ~results; the node's own drops and transport losses from /diagnostics)",
        f"{'':<6} | {'sent':>5} {'results':>7} | {'lat p50':>8} {'p95':>7} {'max':>7} ms | "
        f"{'node dropped':>12} {'lost: gaps':>10} {'middleware':>10} | {'in node p50/p95':>16}",
    ]
    with tempfile.TemporaryDirectory() as tmp:
        path = build_recognizer(Path(tmp))
        lines.append(f"{'bare':<6} | predict back to back: {bare(path):.1f} ms a frame")
        for ros in (1, 2):
            r = run_version(ros, path, seconds, hz, Path(tmp))
            name = f"ROS {ros}"
            if "skipped" in r:
                lines.append(f"{name:<6} | {r['skipped']}")
                continue
            ms = [1000 * x for x in r["latency_s"]]
            f = r["frames"]
            lines.append(
                f"{name:<6} | {r['sent']:5d} {len(ms):7d} | {_percentile(ms, 50):8.1f} {_percentile(ms, 95):7.1f} "
                f"{max(ms, default=float('nan')):7.1f} ms | {f.get('frames dropped', '?'):>12} "
                f"{f.get('frames lost in transport (stamp gaps)', '?'):>10} "
                f"{f.get('frames lost in transport (middleware)', '?'):>10} | "
                f"{f.get('latency median ms', '?'):>7}/{f.get('latency p95 ms', '?'):>6} ms"
            )
    return lines


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m studio.bench.node_ros", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--seconds", type=float, default=10.0, help="seconds of frames per ROS version (default 10)"
    )
    ap.add_argument("--hz", type=float, default=HZ, help=f"frame rate (default {HZ:g})")
    args = ap.parse_args(argv)
    for line in table(args.seconds, args.hz):
        print(line, flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
