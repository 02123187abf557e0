"""A ROS 1 node: recognizers on a camera topic, the tracked states published. The only module importing rospy.

Subscribes to one image topic carrying sensor_msgs/Image (rgb8, bgr8, mono8) or sensor_msgs/CompressedImage —
whichever the publisher sends, read from the connection header — decoded with NumPy / OpenCV as `studio watch`
does (no cv_bridge: Debian's is built against another NumPy). Publishes, in the node's private namespace:

- `~<name>/probability` (std_msgs/Float32) every frame: the frame's p (calibrated, else 1.0/0.0 from the label;
  NaN when the recognizer was unsure);
- `~<name>/state` (std_msgs/String) and `~<name>/positive` (std_msgs/Bool), latched, on events only;
- `~summary` (std_msgs/String, latched): JSON of every recognizer's state, since when and its smoothed p.

Frame time is the image header's stamp, else the node's clock. The subscriber's queue holds one frame: a slow
model skips frames rather than falling behind the robot. Kept small so that a ROS 2 twin is a short file.
"""

from __future__ import annotations

import json
import math
from typing import Any

import rospy
from std_msgs.msg import Bool, Float32, String

from studio.runtime.sources import SourceError, decode_message
from studio.runtime.tracker import TrackedSet, frame_p

IMAGE_TYPES = ("sensor_msgs/Image", "sensor_msgs/CompressedImage")


class Node:
    """The publishers and the subscriber around one TrackedSet."""

    def __init__(self, tracked: TrackedSet, image_topic: str) -> None:
        from sensor_msgs.msg import CompressedImage, Image

        self.tracked = tracked
        self.image_topic = image_topic
        self._classes = {"sensor_msgs/Image": Image, "sensor_msgs/CompressedImage": CompressedImage}
        self.prob = {}
        self.state = {}
        self.positive = {}
        for name in tracked.trackers:
            topic = _topic_name(name)
            self.prob[name] = rospy.Publisher(f"~{topic}/probability", Float32, queue_size=1)
            self.state[name] = rospy.Publisher(f"~{topic}/state", String, queue_size=1, latch=True)
            self.positive[name] = rospy.Publisher(f"~{topic}/positive", Bool, queue_size=1, latch=True)
        self.summary = rospy.Publisher("~summary", String, queue_size=1, latch=True)
        self.frames = 0
        self._publish_summary()
        self.sub = rospy.Subscriber(image_topic, rospy.AnyMsg, self._on_image, queue_size=1, buff_size=2**26)

    def _on_image(self, raw: Any) -> None:
        try:
            msgtype = raw._connection_header["type"]
            cls = self._classes.get(msgtype)
            if cls is None:
                raise SourceError(f"{self.image_topic} carries {msgtype}, not {' or '.join(IMAGE_TYPES)}")
            msg = cls().deserialize(raw._buff)
            rgb = decode_message(msg, msgtype)
            stamp = msg.header.stamp
            t = stamp.to_sec() if (stamp.secs or stamp.nsecs) else rospy.get_time()
            last = self.tracked.last_t()
            if (
                last is not None and t < last
            ):  # the clock jumped back (a bag played in a loop, sim time reset)
                rospy.logwarn(f"studio: time went back from {last:.3f} to {t:.3f} s: tracking starts afresh")
                self.tracked.reset()
            step = self.tracked.update(t, rgb)
        except Exception as err:  # a bad frame must not kill the node; say so, once in a while
            rospy.logerr_throttle(5.0, f"studio: frame on {self.image_topic} skipped: {err}")
            return
        self.frames += 1
        for name, pred in step.predictions.items():
            p = frame_p(pred)
            self.prob[name].publish(Float32(math.nan if p is None else p))
        for ev in step.events:
            tracker = self.tracked.trackers[ev.recognizer]
            self.state[ev.recognizer].publish(String(ev.state))
            self.positive[ev.recognizer].publish(Bool(ev.state == tracker.positive))
            rospy.loginfo(f"studio: {ev.recognizer} → {ev.state} at t={ev.t:.3f} (frame {ev.frame})")
        if step.events:
            self._publish_summary()

    def _publish_summary(self) -> None:
        doc = {"image_topic": self.image_topic, "frames": self.frames, "recognizers": self.tracked.summary()}
        self.summary.publish(String(json.dumps(doc)))


def _topic_name(name: str) -> str:
    """A recognizer's name as a ROS graph name (letters, digits, underscores; not starting with a digit)."""
    out = "".join(c if c.isalnum() or c == "_" else "_" for c in name) or "recognizer"
    return out if not out[0].isdigit() else f"r_{out}"


def run(tracked: TrackedSet, image_topic: str, node_name: str = "studio") -> None:
    """Start the node and spin until shutdown (Ctrl-C, rosnode kill, the master going away)."""
    rospy.init_node(node_name, anonymous=False, disable_signals=False)
    Node(tracked, image_topic)
    rospy.loginfo(f"studio: {len(tracked.trackers)} recognizers on {image_topic}")
    rospy.spin()
