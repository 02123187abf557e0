"""`studio ros1` through a real roscore: the door frames as sensor_msgs/Image then CompressedImage, what it publishes.

A roscore on a free port, the node (`python -m studio ros1`), and a driver process that publishes the door frames at
15 Hz, paced by its clock, with header stamps 1/15 s apart (as a camera does: it does not wait for the node, whose
one-frame mailbox may drop a frame when it falls behind), and records every message the node sends. What is asserted
holds whichever frames were dropped: each result carries a published stamp and that frame's verdict, one backdated
change per real change, to the first open frame the node saw. The driver and the node append Debian's dist-packages after the venv's, as `studio ros1`
does; this process never imports rospy. Skipped only when ROS 1 is not installed and not under CI.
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
import xmlrpc.client
from pathlib import Path

import numpy as np
import pytest

from studio.cli.ros1_cmd import DEBIAN_PACKAGES
from tests import fixtures_models
from tests import fixtures_robot as fr
from tests.workers import free_port

tiny_itr = fixtures_models.tiny_itr
REPO = Path(__file__).resolve().parents[1]
NODE = "studio_test"
STAMP0 = 100.0  # the frames' header stamps: STAMP0 + i / HZ
HZ = 15.0
#: closed, a 2-frame flip, closed, the real change (20 frames open), a 2-frame flip, open: at 15 Hz a flip lasts
#: 0.13 s, shorter than the 0.5 s dwell; every run that must change the state lasts at least 1 s, so it does even
#: when the node drops some of its frames
SEQ = "c" * 15 + "oo" + "c" * 10 + "o" * 20 + "cc" + "o" * 15
CHANGE = 27

DRIVER = r"""
import json, sys, time
from studio.cli.ros1_cmd import import_rospy
import_rospy()  # as `studio ros1` does: Debian's rospy and ROS 1 messages, the venv's numpy
import numpy as np
import rospy
from sensor_msgs.msg import Image
from std_msgs.msg import Bool, Float32, String

job = json.loads(sys.argv[1])
frames = np.load(job["frames"])["frames"]
node = job["node"]
rospy.init_node("driver", disable_signals=True)
got = {"probability": [], "state": [], "positive": [], "summary": [], "results": [], "diagnostics": []}
def keep(key, conv):
    return lambda m: got[key].append((len(got["probability"]), conv(m.data)))
rospy.Subscriber(f"/{node}/door/probability", Float32, lambda m: got["probability"].append(float(m.data)))
rospy.Subscriber(f"/{node}/door/state", String, keep("state", str))
rospy.Subscriber(f"/{node}/door/positive", Bool, keep("positive", bool))
rospy.Subscriber(f"/{node}/summary", String, keep("summary", json.loads))
from diagnostic_msgs.msg import DiagnosticArray
def result(m):
    vals = {kv.key: kv.value for kv in m.status[0].values}
    got["results"].append((m.header.stamp.to_sec(), m.header.frame_id, m.status[0].name, vals["verdict"]))
rospy.Subscriber(f"/{node}/results", DiagnosticArray, result, queue_size=100)
rospy.Subscriber("/diagnostics", DiagnosticArray, lambda m: got["diagnostics"].append(
    {s.name: [s.level, s.message, {kv.key: kv.value for kv in s.values}] for s in m.status}))
import cv2
from sensor_msgs.msg import CompressedImage
sent = 0
for phase in ("raw", "compressed"):  # one publisher after the other on the same topic: the node reads either
    cls = Image if phase == "raw" else CompressedImage
    pub = rospy.Publisher(job["topic"], cls, queue_size=10)
    deadline, again = time.time() + 120, time.time() + 10
    while pub.get_num_connections() == 0 or not got["summary"]:
        if time.time() > deadline:
            raise SystemExit("the node never subscribed (or never latched ~summary)")
        if time.time() > again and pub.get_num_connections() == 0:
            # the same process re-registering a topic: the master's publisherUpdate for the unregistered
            # publisher and for this one carry the same URI and can reach the node in either order
            pub.unregister()
            time.sleep(0.5)
            pub, again = rospy.Publisher(job["topic"], cls, queue_size=10), time.time() + 10
        time.sleep(0.05)
    msgs = []  # encoded before the clock starts, so the pace is the publisher's, not the encoder's
    for f in frames:
        h, w, _ = f.shape
        if phase == "raw":
            msg = Image(height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3, data=f.tobytes())
        else:
            msg = CompressedImage(format="png", data=cv2.imencode(".png", f[..., ::-1])[1].tobytes())
        msg.header.frame_id = "head_camera"
        msgs.append(msg)
    start = time.monotonic()
    for i, msg in enumerate(msgs):  # at 15 Hz by the clock: frame i leaves at start + i / HZ
        time.sleep(max(0.0, start + i / job["hz"] - time.monotonic()))
        msg.header.stamp = rospy.Time.from_sec(job["stamp0"] + sent / job["hz"])
        pub.publish(msg)
        got.setdefault("published", []).append(msg.header.stamp.to_sec())
        sent += 1
    # the positive signal that the phase is done: the last frame is never dropped (the mailbox keeps the newest)
    last, deadline = got["published"][-1], time.time() + 60
    while not any(abs(r[0] - last) < 1e-6 for r in got["results"]):
        if time.time() > deadline:
            raise SystemExit(f"no result for the last {phase} frame, stamped {last}")
        time.sleep(0.01)
    pub.unregister()
def counted(d):  # a /diagnostics array that counts every frame sent and every result received
    v = d.get(f"/{node}: frames", [0, 0, {}])[2]
    return v.get("frames in") == str(sent) and v.get("frames processed") == str(len(got["results"]))
deadline = time.time() + 30
while not any(counted(d) for d in got["diagnostics"]):
    if time.time() > deadline:
        raise SystemExit("no /diagnostics counting every frame")
    time.sleep(0.05)
print("RESULT " + json.dumps(got))
"""


def _need_ros1() -> None:
    if shutil.which("roscore") is None or not Path("/usr/lib/python3/dist-packages/rospy").is_dir():
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true but ROS 1 is missing: apt-get install {DEBIAN_PACKAGES}")
        pytest.skip("ROS 1 (roscore, python3-rospy) is not installed")


def _ros_env(tmp: Path) -> dict[str, str]:
    env = dict(os.environ)
    env.update(
        ROS_MASTER_URI=f"http://127.0.0.1:{free_port()}",
        ROS_HOSTNAME="127.0.0.1",
        ROS_HOME=str(tmp),
        ROS_LOG_DIR=str(tmp / "log"),
        PYTHONPATH=str(REPO) + os.pathsep + env.get("PYTHONPATH", ""),
    )
    return env


def _start_roscore(env: dict[str, str]) -> subprocess.Popen:
    port = env["ROS_MASTER_URI"].rsplit(":", 1)[1]
    core = subprocess.Popen(
        ["roscore", "-p", port],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    master = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"])
    deadline = time.time() + 60
    while True:
        try:
            master.getSystemState("/test")
            return core
        except OSError:
            if time.time() > deadline or core.poll() is not None:
                os.killpg(core.pid, signal.SIGTERM)
                pytest.fail("roscore did not start")
            time.sleep(0.2)


def _start_node(args: list[str], env: dict[str, str]) -> subprocess.Popen:
    """`studio ros1 ARGS` in a session of its own (so _stop can signal its group), its output on one pipe."""
    return subprocess.Popen(
        [sys.executable, "-m", "studio", "ros1", *args],
        env=env,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )


def _stop(proc: subprocess.Popen, sig: int = signal.SIGINT) -> str:
    if proc.poll() is None:
        os.killpg(proc.pid, sig)
    try:
        return proc.communicate(timeout=30)[0] or ""
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.communicate()[0] or ""


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory):
    _need_ros1()
    tmp = tmp_path_factory.mktemp("ros")
    env = _ros_env(tmp)
    core = _start_roscore(env)
    yield env, tmp
    _stop(core)


def test_node_publishes_one_backdated_change_through_a_real_roscore(ros_env, tiny_itr):
    env, tmp = ros_env
    rec_path = fr.build_recognizer(tiny_itr, tmp / "door.json")
    frames = fr.sequence_frames(SEQ)
    assert fr.verdicts(rec_path, frames, tiny_itr) == SEQ  # the recognizer's verdict is known
    np.savez(tmp / "frames.npz", frames=np.stack(frames))
    node = _start_node([str(rec_path), "--image-topic", fr.TOPIC, "--image-type", "any", "--name", NODE], env)
    try:
        job = {
            "frames": str(tmp / "frames.npz"),
            "node": NODE,
            "topic": fr.TOPIC,
            "stamp0": STAMP0,
            "hz": HZ,
        }
        drv = subprocess.run(
            [sys.executable, "-c", DRIVER, json.dumps(job)],
            env=env,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        os.killpg(node.pid, signal.SIGINT)
        try:
            node_out = node.communicate(timeout=20)[0]
        except subprocess.TimeoutExpired:
            os.killpg(node.pid, signal.SIGKILL)
            node_out = node.communicate()[0]
    line = [x for x in drv.stdout.splitlines() if x.startswith("RESULT ")]
    assert drv.returncode == 0 and line, f"driver:\n{drv.stderr[-3000:]}\nnode:\n{node_out[-3000:]}"
    got = json.loads(line[-1][len("RESULT ") :])

    # published at 15 Hz: header stamps 1/15 s apart, both passes one after the other
    n = len(SEQ)
    stamps = [STAMP0 + i / HZ for i in range(2 * n)]
    assert got["published"] == pytest.approx(stamps, abs=1e-6)
    # ~results: one per processed frame, each carrying a published stamp (in order, none twice), the image's
    # frame_id and that frame's own verdict; the node may drop frames, never the last of a pass (its mailbox keeps
    # the newest), and the first of each pass finds it idle
    index = {round((t - STAMP0) * HZ): t for t in stamps}
    seen = [round((r[0] - STAMP0) * HZ) for r in got["results"]]
    assert [r[0] for r in got["results"]] == pytest.approx([index[k] for k in seen], abs=1e-6)
    assert seen == sorted(set(seen)) and {0, n - 1, n, 2 * n - 1} <= set(seen)
    assert {(r[1], r[2]) for r in got["results"]} == {("head_camera", "door")}
    assert "".join(r[3][0] for r in got["results"]) == "".join((SEQ * 2)[k] for k in seen)
    # every processed frame's probability (uncalibrated: 1.0 / 0.0 from the label), in the order of the results
    assert "".join("o" if p == 1.0 else "c" for p in got["probability"]) == "".join(
        r[3][0] for r in got["results"]
    )
    # state and positive: latched, on events only — the first state, then one change per real change, none for
    # the flips (the second pass starts shut: closed again, open at its CHANGE)
    assert [s for _, s in got["state"]] == ["closed", "open", "closed", "open"]
    assert [b for _, b in got["positive"]] == [False, True, False, True]
    summary = got["summary"][-1][1]
    assert summary["image_topic"] == fr.TOPIC
    door = summary["recognizers"]["door"]
    assert door["state"] == "open"
    # backdated, in header stamps: to the first frame of the second pass's open run that the node processed
    first_open = min(k for k in seen if k >= n + CHANGE)
    assert door["since"] == pytest.approx(stamps[first_open], abs=1e-6)
    # /diagnostics: the node's counters and the recognizer's model
    diag = [
        d
        for d in got["diagnostics"]
        if d.get(f"/{NODE}: frames", [0, 0, {}])[2].get("frames processed") == str(len(seen))
    ]
    level, _, values = diag[-1][f"/{NODE}: door"]
    assert level == 0 and values["model"] == "tiny:itr" and values["threads"] == "1"
    counters = diag[-1][f"/{NODE}: frames"][2]
    assert counters["frames in"] == str(2 * n)
    assert int(counters["frames processed"]) + int(counters["frames dropped"]) == 2 * n


LAUNCH_DRIVER = r"""
import json, sys, time
from studio.cli.ros1_cmd import import_rospy
import_rospy()
import numpy as np
import rosgraph
import rospy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image
from std_msgs.msg import Float32, String
from std_srvs.srv import Trigger

job = json.loads(sys.argv[1])
node, topic = job["node"], job["topic"]
rospy.init_node("launch_driver", disable_signals=True)
master = rosgraph.Master("/launch_driver")
deadline = time.time() + 120
while not any(t == topic and node in subs for t, subs in master.getSystemState()[1]):
    if time.time() > deadline:
        raise SystemExit(f"{node} never subscribed to {topic}: {master.getSystemState()[1]}")
    time.sleep(0.1)
got = {"types": dict(master.getTopicTypes()), "probability": [], "diagnostics": []}  # before any publisher
rospy.Subscriber(f"{node}/door/probability", Float32, lambda m: got["probability"].append(float(m.data)))
rospy.Subscriber("/diagnostics", DiagnosticArray, lambda m: got["diagnostics"].append(
    {s.name: {kv.key: kv.value for kv in s.values} for s in m.status}))
pub = rospy.Publisher(topic, Image, queue_size=10)
while pub.get_num_connections() == 0:
    if time.time() > deadline:
        raise SystemExit("the node never connected")
    time.sleep(0.05)
frames = np.load(job["frames"])["frames"]
def send(i, f):
    h, w, _ = f.shape
    msg = Image(height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3, data=f.tobytes())
    msg.header.stamp = rospy.Time.from_sec(10.0 + 0.25 * i)
    pub.publish(msg)
    wait = time.time() + 30
    while len(got["probability"]) <= i:
        if time.time() > wait:
            raise SystemExit(f"no probability for frame {i}")
        time.sleep(0.01)
for i, f in enumerate(frames):
    send(i, f)
rospy.wait_for_service(f"{node}/reload", timeout=30)
reload = rospy.ServiceProxy(f"{node}/reload", Trigger)
answer = reload()
got["reload"] = [answer.success, answer.message]
# a subscriber that comes late gets the latched state
late = []
rospy.Subscriber(f"{node}/door/state", String, lambda m: late.append(m.data))
wait = time.time() + 30
while not late:
    if time.time() > wait:
        raise SystemExit("the late subscriber got no latched state")
    time.sleep(0.05)
got["late"] = late
# a bad file: refused, and the old recognizer still answers
with open(job["recognizer"], "w") as fh:
    fh.write('{"schema_version": 3')
answer = reload()
got["bad_reload"] = [answer.success, answer.message]
send(len(frames), frames[-1])
wait = time.time() + 30
while not any(f"{node}: frames" in d for d in got["diagnostics"]):
    if time.time() > wait:
        raise SystemExit("no /diagnostics")
    time.sleep(0.05)
print("RESULT " + json.dumps(got))
"""


def test_roslaunch_starts_the_shipped_launch_file_with_a_remap_and_private_params(ros_env, tiny_itr):
    env, tmp = ros_env
    (tmp / "launch").mkdir()
    rec_path = fr.build_recognizer(tiny_itr, tmp / "launch" / "door.json")
    frames = fr.sequence_frames("ccoooo")
    np.savez(tmp / "launch" / "frames.npz", frames=np.stack(frames))
    env = dict(
        env,
        ROS_PACKAGE_PATH=str(REPO / "ros") + os.pathsep + env.get("ROS_PACKAGE_PATH", ""),
        STUDIO_PYTHON=sys.executable,
    )
    launch = subprocess.Popen(
        [
            "roslaunch",
            "state_studio_ros1",
            "studio.launch",
            f"recognizers:={rec_path}",
            "image:=/cam_remapped",
            "name:=studio_launch",
            "threads:=2",
        ],
        env=env,
        cwd=tmp,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        job = {
            "frames": str(tmp / "launch" / "frames.npz"),
            "node": "/studio_launch",
            "topic": "/cam_remapped",
            "recognizer": str(rec_path),
        }
        drv = subprocess.run(
            [sys.executable, "-c", LAUNCH_DRIVER, json.dumps(job)],
            env=env,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        out = _stop(launch)
    line = [x for x in drv.stdout.splitlines() if x.startswith("RESULT ")]
    assert drv.returncode == 0 and line, f"driver:\n{drv.stderr[-3000:]}\nroslaunch:\n{out[-3000:]}"
    got = json.loads(line[-1][len("RESULT ") :])
    assert got["types"]["/cam_remapped"] == "sensor_msgs/Image"  # the remap, and a typed subscription
    # the bad file's frame is the old recognizer's answer (the last frame again: open)
    assert "".join("o" if p == 1.0 else "c" for p in got["probability"]) == "ccoooo" + "o"
    assert got["reload"] == [True, "door: unchanged"]
    assert got["late"] == ["open"]  # latched
    assert (
        got["bad_reload"][0] is False
        and "door: refused, the old recognizer keeps running" in got["bad_reload"][1]
    )
    frames_status = got["diagnostics"][-1]["/studio_launch: frames"]
    assert frames_status["threads"] == "2"  # the launch file's <param>, read as ~threads
    assert frames_status["image topic"] == "/cam_remapped"


def test_node_exits_non_zero_when_its_roscore_is_killed(tiny_itr, tmp_path):
    _need_ros1()
    env = _ros_env(tmp_path)
    core = _start_roscore(env)
    rec_path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    # PYTHONUNBUFFERED: each log line as it is written (the test waits on one)
    node = _start_node([str(rec_path), "--name", "studio_orphan"], dict(env, PYTHONUNBUFFERED="1"))
    lines: list[str] = []
    up = threading.Event()

    def read() -> None:
        assert node.stdout is not None
        for line in node.stdout:
            lines.append(line)
            if (
                "recognizers on" in line
            ):  # logged once every topic and service is registered, the timer running
                up.set()
        up.set()

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    try:
        # the event, not a deadline: a master killed while rospy still registers a topic leaves rospy retrying
        # that registration for ever (before the node's master check runs), which is what a loaded machine did
        up.wait(timeout=300)
        assert node.poll() is None and any("recognizers on" in ln for ln in lines), "".join(lines)[-3000:]
        master = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"])
        # the master itself, as a crash would take it (roscore starts rosmaster in a session of its own)
        os.kill(master.getPid("/test")[2], signal.SIGKILL)
        rc = node.wait(timeout=300)  # the node's own check: three missed seconds
    finally:
        if node.poll() is None:
            os.killpg(node.pid, signal.SIGKILL)
            node.wait()
        reader.join(timeout=30)
        _stop(core)
    out = "".join(lines)
    assert rc == 1, out[-3000:]
    assert "is gone: exiting" in out


def test_node_exits_with_one_line_when_its_roscore_dies_while_it_is_starting(tiny_itr, tmp_path):
    """Issue 29: the master killed as soon as the node has begun to register with it (rospy's /rosout, in
    init_node, which blocks until every registration went through), while its files load and its topics register: the node exits 1 for respawn with the line saying why — not a
    traceback, and not rospy retrying its registrations for ever. Two recognizers make the start long enough
    that the kill lands inside it; after the start the timer's check (test above) says the same."""
    _need_ros1()
    env = _ros_env(tmp_path)
    core = _start_roscore(env)
    paths = [fr.build_recognizer(tiny_itr, tmp_path / f"{n}.json") for n in ("door", "door_b")]
    master = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"])
    rosmaster = master.getPid("/test")[2]
    node = _start_node([*map(str, paths), "--name", "studio_early"], dict(env, PYTHONUNBUFFERED="1"))
    try:
        # the event: the node's first registration on the master (init_node's /rosout publisher)
        while not any("/studio_early" in nodes for _, nodes in master.getSystemState("/test")[2][0]):
            assert node.poll() is None, node.communicate()[0][-3000:]
            time.sleep(0.01)
        os.kill(rosmaster, signal.SIGKILL)
        out = node.communicate(timeout=120)[0]  # the failure: rospy retrying its registration for ever
    finally:
        if node.poll() is None:
            os.killpg(node.pid, signal.SIGKILL)
            node.communicate()
        _stop(core)
    assert node.returncode == 1, out[-3000:]
    assert "is gone" in out and "exiting (status 1)" in out, out[-3000:]
    assert "Traceback" not in out, out[-3000:]


REMAP_DRIVER = r"""
import json, sys, time
from studio.cli.ros1_cmd import import_rospy
import_rospy()
import cv2
import numpy as np
import rosgraph
import rospy
from rosgraph_msgs.msg import Log
from sensor_msgs.msg import CompressedImage
from std_msgs.msg import Float32, Float32MultiArray, String
from std_srvs.srv import Trigger

job = json.loads(sys.argv[1])
node, topic = job["node"], job["topic"]
rospy.init_node("remap_driver", disable_signals=True)
master = rosgraph.Master("/remap_driver")
got = {"probability": [], "probabilities": [], "rosout": [], "state": []}
rospy.Subscriber("/rosout", Log, lambda m: got["rosout"].append(m.msg))
deadline = time.time() + 120
while not any(t == topic and node in subs for t, subs in master.getSystemState()[1]):
    if time.time() > deadline:
        raise SystemExit(f"{node} never subscribed to {topic}: {master.getSystemState()[1]}")
    time.sleep(0.1)
got["types"] = dict(master.getTopicTypes())
# no camera yet: the node says which topic and type it waits for
while not any("no publisher on " + topic in m for m in got["rosout"]):
    if time.time() > deadline:
        raise SystemExit("no WARN about the missing publisher: " + json.dumps(got["rosout"]))
    time.sleep(0.1)
got["warn"] = next(m for m in got["rosout"] if "no publisher on " + topic in m)
rospy.Subscriber(f"{node}/door/probability", Float32, lambda m: got["probability"].append(float(m.data)))
rospy.Subscriber(f"{node}/door/probabilities", Float32MultiArray, lambda m: got["probabilities"].append(
    [[d.label for d in m.layout.dim], list(m.data)]))
pub = rospy.Publisher(topic, CompressedImage, queue_size=10)
while pub.get_num_connections() == 0:
    if time.time() > deadline:
        raise SystemExit("the node never connected")
    time.sleep(0.05)
frames = np.load(job["frames"])["frames"]
stamp = [10.0]
def send(f):
    msg = CompressedImage(format="png", data=cv2.imencode(".png", f[..., ::-1])[1].tobytes())
    stamp[0] += 1 / 15
    msg.header.stamp = rospy.Time.from_sec(stamp[0])
    n = len(got["probability"])
    pub.publish(msg)
    wait = time.time() + 30
    while len(got["probability"]) <= n:
        if time.time() > wait:
            raise SystemExit("no probability for a frame")
        time.sleep(0.01)
for f in frames:
    send(f)
states = []
rospy.Subscriber(f"{node}/door/state", String, lambda m: states.append(m.data))
wait = time.time() + 30
while states[-1:] != ["closed"]:
    if time.time() > wait:
        raise SystemExit(f"no closed state: {states}")
    time.sleep(0.05)
# live tracking: rosparam set, then ~set_parameters applies it (checked as the file's tracking block is)
rospy.wait_for_service(f"{node}/set_parameters", timeout=30)
apply = rospy.ServiceProxy(f"{node}/set_parameters", Trigger)
rospy.set_param(f"{node}/min_dwell", 0.25)
answer = apply()
got["set"] = [answer.success, answer.message]
rospy.set_param(f"{node}/p_high", 0.3)
answer = apply()
got["bad_set"] = [answer.success, answer.message]
rospy.delete_param(f"{node}/p_high")
got["unchanged"] = apply().message
reset = rospy.ServiceProxy(f"{node}/reset", Trigger)
got["reset"] = reset().success
# The reset's `unknown` reaches this process's open connection first: rospy hands a new subscriber of a topic it
# already subscribes to the last message that connection latched, so a late subscriber made before `unknown`
# arrived got the old `closed` first (seen under load, -n 3). Wait for it, then subscribe late.
wait = time.time() + 30
while states[-1:] != ["unknown"]:
    if time.time() > wait:
        raise SystemExit(f"no unknown state after the reset: {states}")
    time.sleep(0.05)
late = []
rospy.Subscriber(f"{node}/door/state", String, lambda m: late.append(m.data))
wait = time.time() + 30
while not late:
    if time.time() > wait:
        raise SystemExit("the late subscriber got no latched state")
    time.sleep(0.05)
got["late"] = late
got["state"] = states
got["written"] = rospy.get_param(f"{node}/studio_written")
got["recognizers_param"] = rospy.get_param(f"{node}/recognizers")
print("RESULT " + json.dumps(got))
"""


def test_compressed_by_remap_live_tracking_and_reset_through_a_real_roscore(ros_env, tiny_itr):
    """Issue 29: `image:=…/compressed` on the command line (as roslaunch passes a remap) subscribes as a
    CompressedImage: the type comes from the resolved name, not the node's own `image`; with no camera yet, a
    WARN names the topic and type; ~set_parameters applies min_dwell and refuses a p_high the file would refuse;
    after ~reset a late subscriber gets `unknown`, not the old state."""
    env, tmp = ros_env
    (tmp / "remap").mkdir()
    rec_path = fr.build_recognizer(tiny_itr, tmp / "remap" / "door.json")
    frames = fr.sequence_frames("c" * 10)
    np.savez(tmp / "remap" / "frames.npz", frames=np.stack(frames))
    topic = "/cam/image_raw/compressed"
    node = _start_node([str(rec_path), "--name", "studio_remap", f"image:={topic}"], env)
    try:
        job = {"frames": str(tmp / "remap" / "frames.npz"), "node": "/studio_remap", "topic": topic}
        drv = subprocess.run(
            [sys.executable, "-c", REMAP_DRIVER, json.dumps(job)],
            env=env,
            cwd=REPO,
            capture_output=True,
            text=True,
            timeout=300,
        )
    finally:
        out = _stop(node)
    line = [x for x in drv.stdout.splitlines() if x.startswith("RESULT ")]
    assert drv.returncode == 0 and line, f"driver:\n{drv.stderr[-3000:]}\nnode:\n{out[-3000:]}"
    got = json.loads(line[-1][len("RESULT ") :])
    # what the node ran with, written back as its ~parameters while it ran, and removed on its clean exit (a
    # later run with other flags must not find them)
    assert got["recognizers_param"] == str(rec_path) and "recognizers" in got["written"]
    code, _, _ = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"]).getParam(
        "/test", "/studio_remap/recognizers"
    )
    assert code != 1, "the node's written-back parameters outlived its clean exit"
    assert got["types"][topic] == "sensor_msgs/CompressedImage"
    assert "sensor_msgs/CompressedImage" in got["warn"]
    assert got["probability"] == [0.0] * 10  # every frame answered: closed
    assert got["probabilities"][0] == [["open", "closed"], [0.0, 1.0]]
    assert got["set"] == [True, "tracking changed: min_dwell=0.25"]
    assert got["bad_set"][0] is False and "p_high must lie in [0.5, 1]" in got["bad_set"][1]
    assert got["unchanged"] == "tracking unchanged"
    assert got["reset"] is True and got["late"] == ["unknown"]


FRAME_DRIVER = r"""
import json, sys, time
from studio.cli.ros1_cmd import import_rospy
import_rospy()
import numpy as np
import rosgraph
import rospy
from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import Image
from std_msgs.msg import Float32, Float32MultiArray, String

job = json.loads(sys.argv[1])
node, topic = job["node"], job["topic"]
rospy.init_node("frame_driver", anonymous=True, disable_signals=True)
KINDS = {  # a subscription's kind: its message class and what is kept of each message
    "float": (Float32, lambda m: float(m.data)),
    "string": (String, lambda m: m.data),
    "probabilities": (Float32MultiArray, lambda m: [[d.label for d in m.layout.dim], [d.size for d in m.layout.dim],
                                                    list(m.data)]),
    "results": (DiagnosticArray, lambda m: [m.header.stamp.to_sec(), m.header.frame_id,
                                            {kv.key: kv.value for kv in m.status[0].values}]),
}
def subscribe(key, suffix, kind, into):
    cls, conv = KINDS[kind]
    into[key] = []
    return rospy.Subscriber(f"{node}/{suffix}", cls, lambda m: into[key].append(conv(m)), queue_size=100)
deadline = time.time() + 180
got = {}
if job.get("await_subscription"):  # the node's own subscription on the master (a respawned node: on the new one)
    master = rosgraph.Master("/frame_driver")
    while not any(t == topic and node in subs for t, subs in master.getSystemState()[1]):
        if time.time() > deadline:
            raise SystemExit(f"{node} never subscribed to {topic}: {master.getSystemState()[1]}")
        time.sleep(0.1)
got["params"] = {name: rospy.get_param(name) for name in job.get("params", [])}
subs = {key: subscribe(key, suffix, kind, got) for key, suffix, kind in job["subs"]}
pub = rospy.Publisher(topic, Image, queue_size=10)
# every link up before the first frame: the node's input and each output a frame is waited on
while pub.get_num_connections() == 0 or any(subs[k].get_num_connections() == 0 for k in job["each"]):
    if time.time() > deadline:
        raise SystemExit("the node never connected")
    time.sleep(0.05)
z = np.load(job["frames"])
frames = [z[f"f{i}"] for i in range(len(z.files))]  # the frames may differ in size
for i, f in enumerate(frames):  # each frame once the previous one's outputs came back: none dropped
    h, w, _ = f.shape
    msg = Image(height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3, data=f.tobytes())
    msg.header.stamp = rospy.Time.from_sec(job["stamp0"] + i * job["dt"])
    msg.header.frame_id = job.get("frame_id", "")
    pub.publish(msg)
    wait, resend = time.time() + 30, time.time() + 10
    while any(len(got[k]) <= i for k in job["each"]):
        if time.time() > wait:
            raise SystemExit(f"no outputs for frame {i}: {[(k, len(got[k])) for k in job['each']]}")
        if i == 0 and job.get("resend_first") and time.time() > resend and not got[job["each"][0]]:
            pub.publish(msg)  # the first may go before TCPROS is ready
            resend = wait
        time.sleep(0.01)
if job.get("until"):  # a last value that must arrive (a latched state or event, after the frames)
    key, value = job["until"]
    wait = time.time() + 30
    while got[key][-1:] != [value]:
        if time.time() > wait:
            raise SystemExit(f"{key} never became {value}: {got[key]}")
        time.sleep(0.05)
if job.get("late"):  # a subscriber that comes after the last frame: what is latched for it
    late = {}
    subscribe("late", job["late"][0], job["late"][1], late)
    wait = time.time() + 30
    while not late["late"]:
        if time.time() > wait:
            raise SystemExit("the late subscriber got nothing latched")
        time.sleep(0.05)
    got["late"] = late["late"]
print("RESULT " + json.dumps(got))
"""


def _save_frames(path: Path, frames: list[np.ndarray]) -> Path:
    """FRAME_DRIVER's frames file (f0, f1, …: the frames may differ in size)."""
    np.savez(path, **{f"f{i}": f for i, f in enumerate(frames)})
    return path


def _drive_frames(env: dict[str, str], job: dict, logs=lambda: "") -> dict:
    """FRAME_DRIVER with `job` (frames, node, topic, stamp0, dt, subs, each; optional frame_id, params,
    await_subscription, resend_first, until, late); what it got. logs(): the node's or roslaunch's output, shown
    when the driver fails."""
    drv = subprocess.run(
        [sys.executable, "-c", FRAME_DRIVER, json.dumps(job)],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    line = [x for x in drv.stdout.splitlines() if x.startswith("RESULT ")]
    if drv.returncode or not line:
        raise AssertionError(f"driver:\n{drv.stderr[-3000:]}\nnode:\n{logs()[-3000:]}")
    return json.loads(line[-1][len("RESULT ") :])


def test_roslaunch_respawns_the_node_with_its_recognizers_after_a_roscore_restart(tiny_itr, tmp_path):
    """Issue 29: a real roscore killed and started again under a real roslaunch (respawn="true"): the new master
    has none of the launch file's parameters, the node exits 1, roslaunch starts it again with the same command
    line (args= carries the recognizers and the params file), and it answers frames against the new master,
    its parameters written back there."""
    _need_ros1()
    env = _ros_env(tmp_path)
    env = dict(
        env,
        ROS_PACKAGE_PATH=str(REPO / "ros") + os.pathsep + env.get("ROS_PACKAGE_PATH", ""),
        STUDIO_PYTHON=sys.executable,
    )
    core = _start_roscore(env)
    rec_path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    frames = _save_frames(tmp_path / "frames.npz", fr.sequence_frames("coco"))
    launch = subprocess.Popen(
        [
            "roslaunch",
            "state_studio_ros1",
            "studio.launch",
            f"recognizers:={rec_path}",
            "image:=/cam_respawn",
            "name:=studio_respawn",
        ],
        env=env,
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    node = "/studio_respawn"
    job = {
        "frames": str(frames),
        "node": node,
        "topic": "/cam_respawn",
        "stamp0": 10.0,
        "dt": 0.25,
        "subs": [["probability", "door/probability", "float"]],
        "each": ["probability"],
        "await_subscription": True,
        "params": ["/run_id", f"{node}/recognizers"],
    }

    def drive() -> dict:
        return _drive_frames(env, job)

    out = None
    try:
        before = drive()
        # the master dies as in a crash (roscore runs rosmaster in a session of its own), then a new roscore
        master = xmlrpc.client.ServerProxy(env["ROS_MASTER_URI"])
        os.kill(master.getPid("/test")[2], signal.SIGKILL)
        _stop(core)
        core = _start_roscore(env)
        after = drive()
    except AssertionError as err:  # what roslaunch and the node said, beside the driver's view
        out = _stop(launch)
        raise AssertionError(f"{err}\nroslaunch:\n{out[-4000:]}") from None
    finally:
        out = _stop(launch) if out is None else out
        _stop(core)
    assert before["probability"] == [0.0, 1.0, 0.0, 1.0], out[-3000:]
    assert after["probability"] == [0.0, 1.0, 0.0, 1.0], out[-3000:]
    assert after["params"]["/run_id"] != before["params"]["/run_id"]  # a new master
    assert after["params"][f"{node}/recognizers"] == str(rec_path)  # written back by the respawned node
    assert "is gone: exiting" in out and "restarting process" in out, out[-3000:]


def test_node_answers_a_k3_recognizer_through_a_real_roscore(ros_env, tiny_itr):
    """Issue 27 point 6 on ROS 1: the K = 3 golden (red / yellow / green) behind `studio ros1`: the latched
    `~light/state` is one of the three states, `~light/probabilities` one p per state (layout labels naming the
    states, summing to 1, the in-process `Recognizer.predict` probs), `~results` the same p's and the verdict
    naming what an unsure frame is unsure between."""
    from studio.runtime import Recognizer
    from tests import test_golden as itr_golden

    env, tmp = ros_env
    (tmp / "k3").mkdir()
    rec_path = tmp / "k3" / "light.json"
    shutil.copyfile(REPO / "tests" / "golden" / "tiny-itr-light-k3.json", rec_path)
    images = itr_golden.images()
    names = ["frame-0"] * 12 + ["frame-1"] + ["frame-5"] * 12  # yellow, one unsure frame, red
    frames = [images[n] for n in names]
    frames_file = _save_frames(tmp / "k3" / "frames.npz", frames)
    rec = Recognizer.load(rec_path, scorer=tiny_itr)
    want = [rec.predict(f) for f in frames]
    assert [w.state for w in want] == ["yellow"] * 12 + ["unsure"] + ["red"] * 12
    topic = "/k3cam/image_raw"
    node = _start_node([str(rec_path), "--name", "studio_k3", "--image-topic", topic], env)
    job = {
        "frames": str(frames_file),
        "node": "/studio_k3",
        "topic": topic,
        "stamp0": 10.0,
        "dt": 1 / 15,
        "subs": [
            ["probabilities", "light/probabilities", "probabilities"],
            ["state", "light/state", "string"],
            ["results", "results", "results"],
        ],
        "each": ["results", "probabilities"],
        "until": ["state", "red"],
    }
    try:
        got = _drive_frames(env, job, lambda: _stop(node))
    finally:
        _stop(node)
    assert got["state"] == ["yellow", "red"] and set(got["state"]) <= set(rec.states)
    assert len(got["probabilities"]) == len(frames)
    for (labels, sizes, data), w in zip(got["probabilities"], want, strict=True):
        assert labels == ["red", "yellow", "green"] and sizes == [1, 1, 1]
        assert sum(data) == pytest.approx(1.0, abs=1e-5)
        assert data == pytest.approx([w.probs[s] for s in labels], abs=1e-5)
    assert [r[0] for r in got["results"]] == pytest.approx(
        [10.0 + i / 15 for i in range(len(frames))], abs=1e-6
    )
    for (_, _, v), w in zip(got["results"], want, strict=True):
        assert (v["verdict"], v["says"]) == (w.state, w.verdict)
        assert [float(v[f"p[{s}]"]) for s in rec.states] == pytest.approx(
            [w.probs[s] for s in rec.states], abs=1e-6
        )


def test_node_publishes_a_continuous_recognizers_progress_and_latched_event_through_a_real_roscore(
    ros_env, tiny_itr
):
    """Issue 28 point 3 on ROS 1: the door-opening golden behind `studio ros1`: `~opening/progress` every frame
    (the in-process ProgressTracker's values on the same stamps), the latched `~opening/event` ending on `done`
    (a late subscriber gets it), `~results` carrying progress with the image's stamps and frame_id."""
    from studio.runtime import Recognizer
    from studio.runtime.progress import ProgressTracker
    from tests import test_golden as itr_golden

    env, tmp = ros_env
    (tmp / "cont").mkdir()
    rec_path = tmp / "cont" / "opening.json"
    shutil.copyfile(REPO / "tests" / "golden" / "tiny-itr-door-continuous.json", rec_path)
    im = itr_golden.images()
    frames = [im["frame-4"]] * 5 + [im["frame-2"]] * 8  # closed (progress 0), then open (1)
    frames_file = _save_frames(tmp / "cont" / "frames.npz", frames)
    stamps = [10.0 + i / 15 for i in range(len(frames))]
    rec = Recognizer.load(rec_path, scorer=tiny_itr)
    tracker = ProgressTracker.for_recognizer(rec)
    want = [
        tracker.update(t, rec.predict(f).level, i)
        for i, (f, t) in enumerate(zip(frames, stamps, strict=True))
    ]
    topic = "/contcam/image_raw"
    node = _start_node([str(rec_path), "--name", "studio_cont", "--image-topic", topic], env)
    job = {
        "frames": str(frames_file),
        "node": "/studio_cont",
        "topic": topic,
        "stamp0": 10.0,
        "dt": 1 / 15,
        "frame_id": "head_camera",
        "subs": [
            ["progress", "opening/progress", "float"],
            ["event", "opening/event", "string"],
            ["results", "results", "results"],
        ],
        "each": ["results", "progress"],
        "resend_first": True,
        "until": ["event", "done"],
        "late": ["opening/event", "string"],
    }
    try:
        got = _drive_frames(env, job, lambda: _stop(node))
    finally:
        _stop(node)
    assert got["progress"] == pytest.approx([w.progress for w in want], abs=1e-6)
    assert got["event"] == [w.events[-1].name for w in want if w.events] and got["late"] == ["done"]
    assert [r[0] for r in got["results"]] == pytest.approx(stamps, abs=1e-6)
    assert {r[1] for r in got["results"]} == {"head_camera"}
    assert [float(r[2]["progress"]) for r in got["results"]] == pytest.approx(
        [w.progress for w in want], abs=1e-6
    )
