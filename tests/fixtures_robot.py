"""A recognizer whose verdict is known, and the door streams the robot-side tests replay through it.

Tiny random models decide nothing meaningful, so the recognizer is constructed, not tuned: its direction is the
difference of tiny:itr's embeddings of the rendered head-camera view of the door shut and open (studio/sim, through
the runtime's own copies and encoder pass), its threshold half-way between their scores. Every test asserts first that it does separate the
frames it is given (after the lossy video codec, too), then asserts on the tracking.

The stream: SEQUENCE, 10 frames per second, shut then open with flips of two frames (0.2 s, shorter than the
0.5 s default dwell) inside each run; the one real change is at frame CHANGE. Its open run is 8 frames: the smoothed
p (α = 0.5) crosses 0.6 on its second frame, and the dwell counts from there (studio.runtime.tracker).
"""

from __future__ import annotations

import functools
import os
from pathlib import Path

import numpy as np

from studio import recognizer as rec
from studio import runtime
from studio.prompts import expand
from studio.tuning import freeze

FPS = 10.0
SEQUENCE = "cccccc" + "oo" + "cccccc" + "oooooooo" + "cc" + "oooooooo"
CHANGE = 14
TOPIC = "/head_camera/rgb/image_raw"
LOG_START_NS = 1_700_000_000 * 10**9  # the logs' clock: the tests expect these stamps back


@functools.lru_cache(maxsize=1)
def rendered_door() -> dict[str, np.ndarray]:
    """The simulated Fetch's head-camera view of the kitchen door, shut and open (MuJoCo EGL), once a process."""
    os.environ.setdefault("MUJOCO_GL", "egl")
    from studio.sim.render import HeadCamera, render_sample
    from studio.sim.scene import Scene

    with HeadCamera(Scene()) as camera:
        return {state: render_sample(camera, "door", state, seed=0, index=0) for state in ("open", "closed")}


def door_frame(is_open: bool, index: int) -> np.ndarray:
    """The robot standing still before the door: one rendered view per state, sensor noise seeded by `index`."""
    base = rendered_door()["open" if is_open else "closed"]
    noise = np.random.default_rng(index).normal(0, 1.5, base.shape)
    return np.clip(base + noise, 0, 255).astype(np.uint8)


def sequence_frames(seq: str = SEQUENCE) -> list[np.ndarray]:
    return [door_frame(ch == "o", i) for i, ch in enumerate(seq)]


def mean_embedding(scorer, frames: list[np.ndarray], n_rand: int, max_shift: float) -> np.ndarray:
    copies = runtime.copies_for(frames, n_rand, max_shift)
    return runtime.embed_copies(scorer, copies, n_rand).mean(axis=(0, 1))


def build_recognizer(scorer, path: Path, name_states=("open", "closed"), n_rand: int = 3) -> Path:
    """The door recognizer: direction e(open) − e(shut) of reference frames, threshold half-way."""
    shut = [door_frame(False, 1000 + i) for i in range(3)]
    wide = [door_frame(True, 2000 + i) for i in range(3)]
    e_shut = mean_embedding(scorer, shut, n_rand, 0.1)
    e_open = mean_embedding(scorer, wide, n_rand, 0.1)
    d = (e_open - e_shut).astype(np.float32)
    threshold = float((e_open @ d + e_shut @ d) / 2)
    prompts = expand(["[open, closed] door"])
    doc = freeze.build(
        kind="itr",
        prompts=prompts,
        weights=[1.0] * len(prompts),
        states=name_states,
        spec=scorer.spec,
        weights_sha256=scorer.weights_sha256,
        preprocess=scorer.preprocess_contract(),
        card=freeze.model_card(spec=scorer.spec, setting="opt", project="door"),
        text_embeddings=scorer.embed_texts([p.text for p in prompts]),
        n_rand=n_rand,
    )
    doc["direction"] = rec.encode_direction(d)
    doc["decision"]["threshold"] = threshold
    rec.validate(doc)
    return rec.save(doc, path)


def verdicts(recognizer_path: Path, frames: list[np.ndarray], scorer) -> str:
    """The recognizer's own verdict per frame as a SEQUENCE-like string ('o' / 'c')."""
    r = runtime.Recognizer.load(recognizer_path, scorer=scorer)
    return "".join("o" if p.label == 1 else "c" for p in r.predict_batch(frames))


def write_video(path: Path, frames: list[np.ndarray], fps: float = FPS) -> Path:
    """MJPG in AVI (lossy): the tests assert on the verdicts of the decoded frames."""
    import cv2

    h, w, _ = frames[0].shape
    out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), fps, (w, h))
    assert out.isOpened(), "OpenCV cannot write MJPG AVI here"
    for f in frames:
        out.write(np.ascontiguousarray(f[..., ::-1]))
    out.release()
    return path


def decoded_video(path: Path) -> list[np.ndarray]:
    import cv2

    cap = cv2.VideoCapture(str(path))
    out = []
    while True:
        ok, bgr = cap.read()
        if not ok:
            break
        out.append(np.ascontiguousarray(bgr[..., ::-1]))
    cap.release()
    return out


def log_ns(i: int) -> int:
    return LOG_START_NS + int(round(i * 1e9 / FPS))


def write_ros1_bag(
    path: Path, frames: list[np.ndarray], topic: str = TOPIC, stamps: list[float] | None = None
) -> Path:
    """sensor_msgs/Image rgb8, header stamps left at zero (the reader must fall back on the log time) unless given."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    Image, Header, Time = (
        ts.types[n] for n in ("sensor_msgs/msg/Image", "std_msgs/msg/Header", "builtin_interfaces/msg/Time")
    )
    with Writer(path) as writer:
        conn = writer.add_connection(topic, Image.__msgtype__, typestore=ts)
        for i, f in enumerate(frames):
            h, w, _ = f.shape
            msg = Image(
                header=Header(seq=i, stamp=_time(Time, stamps[i] if stamps else 0.0), frame_id="head_camera"),
                height=h,
                width=w,
                encoding="rgb8",
                is_bigendian=0,
                step=w * 3,
                data=np.ascontiguousarray(f).reshape(-1),
            )
            writer.write(conn, log_ns(i), ts.serialize_ros1(msg, Image.__msgtype__))
    return path


def _time(Time, t: float):
    sec = int(t)
    return Time(sec=sec, nanosec=int(round((t - sec) * 1e9)))


def write_ros2_mcap(
    folder: Path, frames: list[np.ndarray], topic: str = TOPIC, compressed: bool = False
) -> Path:
    """A ROS 2 bag folder (MCAP storage); Image bgr8, or CompressedImage PNG. Header stamps zero (log time used)."""
    import cv2
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    Header, Time = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    kind = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    Msg = ts.types[kind]
    with Writer(folder, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conn = writer.add_connection(topic, kind, typestore=ts)
        for i, f in enumerate(frames):
            header = Header(stamp=Time(sec=0, nanosec=0), frame_id="head_camera")
            bgr = np.ascontiguousarray(f[..., ::-1])
            if compressed:
                ok, png = cv2.imencode(".png", bgr)
                msg = Msg(header=header, format="png", data=png.reshape(-1))
            else:
                h, w, _ = f.shape
                msg = Msg(
                    header=header,
                    height=h,
                    width=w,
                    encoding="bgr8",
                    is_bigendian=0,
                    step=w * 3,
                    data=bgr.reshape(-1),
                )
            writer.write(conn, log_ns(i), ts.serialize_cdr(msg, kind))
    return folder
