"""`studio ros1` through a real roscore: the door frames as sensor_msgs/Image then CompressedImage, what it publishes.

A roscore on a free port, the node (`python -m studio ros1`), and a driver process that publishes the frames one at
a time (waiting for each frame's probability, so none is dropped by the node's one-frame queue) and records every
message the node sends. The driver and the node append Debian's dist-packages after the venv's, as `studio ros1`
does; this process never imports rospy. Skipped only when ROS 1 is not installed and not under CI.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import xmlrpc.client
from pathlib import Path

import numpy as np
import pytest

from tests import fixtures_models
from tests import fixtures_robot as fr

tiny_itr = fixtures_models.tiny_itr
REPO = Path(__file__).resolve().parents[1]
NODE = "studio_test"
STAMP0 = 100.0  # the frames' header stamps: STAMP0 + i / FPS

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
got = {"probability": [], "state": [], "positive": [], "summary": []}
def keep(key, conv):
    return lambda m: got[key].append((len(got["probability"]), conv(m.data)))
rospy.Subscriber(f"/{node}/door/probability", Float32, lambda m: got["probability"].append(float(m.data)))
rospy.Subscriber(f"/{node}/door/state", String, keep("state", str))
rospy.Subscriber(f"/{node}/door/positive", Bool, keep("positive", bool))
rospy.Subscriber(f"/{node}/summary", String, keep("summary", json.loads))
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
    for f in frames:
        h, w, _ = f.shape
        if phase == "raw":
            msg = Image(height=h, width=w, encoding="rgb8", is_bigendian=0, step=w * 3, data=f.tobytes())
        else:
            msg = CompressedImage(format="png", data=cv2.imencode(".png", f[..., ::-1])[1].tobytes())
        msg.header.stamp = rospy.Time.from_sec(job["stamp0"] + sent / job["fps"])
        pub.publish(msg)
        deadline = time.time() + 30
        while len(got["probability"]) <= sent:
            if time.time() > deadline:
                raise SystemExit(f"no probability for frame {sent} ({phase})")
            time.sleep(0.005)
        sent += 1
    pub.unregister()
time.sleep(1.0)  # the latched state messages of the last frames
print("RESULT " + json.dumps(got))
"""


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ros_env(tmp_path_factory):
    if shutil.which("roscore") is None or not Path("/usr/lib/python3/dist-packages/rospy").is_dir():
        if os.environ.get("CI") == "true":
            pytest.fail(
                "CI=true but ROS 1 is missing: apt-get install ros-core python3-rospy python3-sensor-msgs python3-std-msgs"
            )
        pytest.skip("ROS 1 (roscore, python3-rospy) is not installed")
    tmp = tmp_path_factory.mktemp("ros")
    port = _free_port()
    env = dict(os.environ)
    env.update(
        ROS_MASTER_URI=f"http://127.0.0.1:{port}",
        ROS_HOSTNAME="127.0.0.1",
        ROS_HOME=str(tmp),
        ROS_LOG_DIR=str(tmp / "log"),
        PYTHONPATH=str(REPO) + os.pathsep + env.get("PYTHONPATH", ""),
    )
    core = subprocess.Popen(
        ["roscore", "-p", str(port)],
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
            break
        except OSError:
            if time.time() > deadline or core.poll() is not None:
                os.killpg(core.pid, signal.SIGTERM)
                pytest.fail("roscore did not start")
            time.sleep(0.2)
    yield env, tmp
    os.killpg(core.pid, signal.SIGINT)
    try:
        core.wait(timeout=20)
    except subprocess.TimeoutExpired:
        os.killpg(core.pid, signal.SIGKILL)


def test_node_publishes_one_backdated_change_through_a_real_roscore(ros_env, tiny_itr):
    env, tmp = ros_env
    rec_path = fr.build_recognizer(tiny_itr, tmp / "door.json")
    frames = fr.sequence_frames()
    assert fr.verdicts(rec_path, frames, tiny_itr) == fr.SEQUENCE  # the recognizer's verdict is known
    np.savez(tmp / "frames.npz", frames=np.stack(frames))
    node = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "studio",
            "ros1",
            str(rec_path),
            "--image-topic",
            fr.TOPIC,
            "--image-type",
            "any",
            "--name",
            NODE,
        ],
        env=env,
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        job = {
            "frames": str(tmp / "frames.npz"),
            "node": NODE,
            "topic": fr.TOPIC,
            "stamp0": STAMP0,
            "fps": fr.FPS,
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

    # every frame's probability (uncalibrated: 1.0 / 0.0 from the label), in order: Image, then CompressedImage
    n = len(fr.SEQUENCE)
    assert "".join("o" if p == 1.0 else "c" for p in got["probability"]) == fr.SEQUENCE * 2
    # state and positive: latched, on events only — the first state, then one change per real change, none for
    # the flips (the second pass starts shut: closed again at its first frame, open at its CHANGE)
    assert [s for _, s in got["state"]] == ["closed", "open", "closed", "open"]
    assert [b for _, b in got["positive"]] == [False, True, False, True]
    confirmed_after = [k for k, s in got["state"] if s == "open"][0]
    assert confirmed_after >= fr.CHANGE + 5  # sent once the 0.5 s dwell was met, not at the first open frame
    summary = got["summary"][-1][1]
    assert summary["image_topic"] == fr.TOPIC and summary["frames"] >= n + fr.CHANGE + 5
    door = summary["recognizers"]["door"]
    assert door["state"] == "open"
    assert door["since"] == pytest.approx(
        STAMP0 + (n + fr.CHANGE) / fr.FPS, abs=1e-6
    )  # backdated, header stamps
