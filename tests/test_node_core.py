"""The ROS nodes' core without a middleware: options and their precedence, the one-frame mailbox, health levels at
their thresholds, and the thread settings the robot paths pass down to torch and onnxruntime."""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from studio.cli.ros2_cmd import split_ros_args
from studio.runtime import node_health as nh
from studio.runtime.node import Incoming, NodeCore
from studio.runtime.node_options import NodeOptionError, NodeSettings, settings_from
from tests import fixtures_models
from tests import fixtures_robot as fr

tiny_itr = fixtures_models.tiny_itr


class Log:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def info(self, msg: str) -> None:
        self.lines.append(msg)

    warn = error = info


def _image(rgb, t: float) -> SimpleNamespace:
    h, w, _ = rgb.shape
    stamp = SimpleNamespace(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))
    return SimpleNamespace(
        header=SimpleNamespace(stamp=stamp, frame_id="cam"),
        encoding="rgb8",
        height=h,
        width=w,
        step=w * 3,
        data=rgb.tobytes(),
    )


def test_a_ros_parameter_wins_over_the_flag_which_wins_over_the_default():
    params = {"threads": 3, "min_dwell": 0.25}
    s = settings_from({"recognizers": ["a.json"], "threads": 2}, params.get, ros=2)
    assert (s.threads, s.min_dwell, s.recognizers) == (3, 0.25, ("a.json",))
    s = settings_from({"recognizers": ["a.json"], "threads": 2}, lambda _n: None, ros=2)
    assert (s.threads, s.min_dwell, s.backend) == (2, None, "auto")
    # a launch file's one string of paths; NaN leaves a tracking value to the recognizer
    s = settings_from({}, {"recognizers": "a.json b.json", "ema_alpha": float("nan")}.get, ros=1)
    assert s.recognizers == ("a.json", "b.json") and s.ema_alpha is None
    with pytest.raises(NodeOptionError, match="'threads' must be int"):
        settings_from({"recognizers": ["a.json"]}, {"threads": "two"}.get, ros=2)
    with pytest.raises(NodeOptionError, match="no recognizer files"):
        settings_from({}, lambda _n: None, ros=1)


def test_ros_args_are_kept_aside_up_to_a_lone_double_dash():
    own, ros = split_ros_args(
        ["ros2", "a.json", "--ros-args", "-p", "threads:=2", "--", "--image-topic", "/c"]
    )
    assert own == ["ros2", "a.json", "--image-topic", "/c"]
    assert ros == ["--ros-args", "-p", "threads:=2"]


def test_a_frame_that_waits_while_a_newer_one_comes_is_dropped_and_counted(tiny_itr, tmp_path):
    path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    core = NodeCore(NodeSettings(recognizers=(str(path),), watch_files=False), "/t", Log())
    frames = [fr.door_frame(False, i) for i in range(3)]
    for i, f in enumerate(frames):
        core.offer(Incoming(_image(f, 10.0 + i), "sensor_msgs/msg/Image", 0.0))
    assert (core.health.frames_in, core.health.dropped) == (3, 2)
    outputs = []
    core.start(outputs.append)
    try:
        deadline = time.monotonic() + 60
        while not outputs:
            assert time.monotonic() < deadline, "the worker never processed the waiting frame"
            time.sleep(0.01)
    finally:
        core.stop()
    assert [o.header.seconds for o in outputs] == [12.0]  # the newest one
    assert outputs[0].header.frame_id == "cam" and core.health.processed == 1


def test_unsure_rate_warns_only_past_the_bands_share_plus_the_slack():
    health = nh.Health()
    rec = health.recognizer("door")
    rec.expected_unsure = 0.25
    for i in range(nh.UNSURE_MIN_FRAMES):  # 7 of 20 = 0.35, exactly 0.25 + 0.10
        rec.unsure.append(i < 7)
    assert health.recognizer_status("/n", "door", "open", ()).level == nh.OK
    rec.unsure.append(True)  # 8 of 21
    status = health.recognizer_status("/n", "door", "open", ())
    assert status.level == nh.WARN and "unsure on 38%" in status.message
    rec.error = "reload refused"
    assert health.recognizer_status("/n", "door", "open", ()).level == nh.ERROR


def test_no_frame_for_five_seconds_warns():
    now = [100.0]
    health = nh.Health(clock=lambda: now[0])
    now[0] += nh.NO_FRAME_WARN_S - 0.01
    assert health.node_status("/n").level == nh.OK
    now[0] += 0.01
    assert health.node_status("/n").level == nh.WARN
    health.received()
    assert health.node_status("/n").level == nh.OK


def test_threads_reach_torch_and_onnxruntime_with_spinning_off(tiny_itr, tmp_path):
    import torch

    from studio.runtime import Recognizer
    from studio.tuning.onnx_checks import attach_beside

    pytest.importorskip("onnxruntime")
    path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(
            2
        )  # the suite runs at one thread (tests/conftest.py): start elsewhere, so 1 is news
        Recognizer.load(path, threads=1)
        assert torch.get_num_threads() == 1
    finally:
        torch.set_num_threads(before)
    import json

    from studio.augment import RESIZE_FIRST
    from studio.recognizer import save

    doc = json.loads(path.read_text())
    doc["preprocess"] = tiny_itr.preprocess_contract(RESIZE_FIRST)
    onnx_path = save(attach_beside(doc, tiny_itr, tmp_path / "tower.json"), tmp_path / "tower.json")
    rec = Recognizer.load(onnx_path, backend="onnx", threads=2)
    opts = rec.scorer.session.get_session_options()
    assert opts.intra_op_num_threads == 2
    assert opts.get_session_config_entry("session.intra_op.allow_spinning") == "0"
    default = Recognizer.load(onnx_path, backend="onnx")
    assert default.scorer is not rec.scorer  # a session per thread count
    assert default.scorer.session.get_session_options().intra_op_num_threads == 0


class _FailingImport:
    """A meta-path finder that makes `import studio.runtime.ros2` fail as a missing `missing` module would."""

    def __init__(self, missing: str) -> None:
        self.missing = missing

    def find_spec(self, name, path=None, target=None):
        if name == "studio.runtime.ros2":
            raise ModuleNotFoundError(f"No module named {self.missing!r}", name=self.missing)
        return None


@pytest.mark.parametrize(
    "missing, says", [("rclpy", "rclpy is not installed"), ("torch", "studio ros2 cannot start")]
)
def test_ros2_says_which_library_is_missing(monkeypatch, missing, says):
    """A node that fails to import for want of torch must not be told to install rclpy."""
    import sys

    from studio.cli.ros2_cmd import import_rclpy

    monkeypatch.delitem(sys.modules, "studio.runtime.ros2", raising=False)
    monkeypatch.setattr(sys, "meta_path", [_FailingImport(missing), *sys.meta_path])
    with pytest.raises(RuntimeError, match=says) as err:
        import_rclpy()
    assert repr(missing) in str(err.value)


#: Issue 30 (8): values a launch file, a params file or `-p` may hand over with the wrong type, each refused by
#: name (a bool is no number, a number no bool, a list no string), and thread counts out of range.
WRONG_TYPED = [
    ("threads", True),
    ("threads", [1, 2]),
    ("threads", "two"),
    ("threads", 100_000),
    ("threads", -1),
    ("threads", 1e300),
    ("p_high", True),
    ("p_high", "high"),
    ("p_high", float("inf")),
    ("min_dwell", {"s": 1}),
    ("watch_files", 7),
    ("watch_files", [True]),
    ("image_topic", 5),
    ("image_topic", ["a", "b"]),
    ("backend", 0.5),
    ("recognizers", 5),
    ("recognizers", [1, 2]),
    ("recognizers", {"a.json": 1}),
]


@pytest.mark.parametrize("ros", [1, 2])
@pytest.mark.parametrize(("name", "value"), WRONG_TYPED, ids=[f"{n}={v!r}" for n, v in WRONG_TYPED])
def test_a_wrong_typed_or_out_of_range_ros_parameter_is_refused_naming_it(name, value, ros):
    params = {"recognizers": ["a.json"], name: value}
    with pytest.raises(NodeOptionError, match=f"{name}"):
        settings_from({}, params.get, ros=ros)


def test_right_typed_ros_parameters_still_pass():
    params = {"recognizers": "a.json", "threads": 4.0, "p_high": 1, "watch_files": 0, "image_topic": "/cam"}
    s = settings_from({}, params.get, ros=1)
    assert (s.threads, s.p_high, s.watch_files, s.image_topic) == (4, 1.0, False, "/cam")


def test_a_wrong_typed_ros2_parameter_is_a_user_error_on_real_rclpy():
    """`-p threads:=abc` on the real rclpy: a typed declaration raised rclpy's InvalidParameterTypeException (a
    traceback); declared with dynamic typing, the value reaches the option table's check."""
    rclpy = pytest.importorskip("rclpy")
    from studio.runtime import ros2

    rclpy.init(args=["studio", "--ros-args", "-p", "threads:=abc"])
    try:
        with pytest.raises(NodeOptionError, match="'threads' must be int"):
            ros2.StudioNode({"recognizers": ["missing.json"]}, "studio_wrong_param")
    finally:
        rclpy.try_shutdown()


# --- issue 29: input types and encodings, health over a window, lost frames, live tracking ---------------------


def test_the_image_type_comes_from_the_resolved_topic_then_from_what_the_publisher_offers():
    from studio.runtime.node_image import image_type_for

    # the remapped name, not the node's own `image`: a CompressedImage by image_transport's convention
    assert image_type_for("auto", "/cam/image_raw/compressed") == "compressed"
    assert image_type_for("auto", "/cam/image_raw") == "raw"
    # the graph: a topic whose name says nothing is read as its publisher offers it (either spelling)
    assert image_type_for("auto", "/cam/jpeg", ["sensor_msgs/msg/CompressedImage"]) == "compressed"
    assert image_type_for("auto", "/cam/jpeg", ["sensor_msgs/CompressedImage"]) == "compressed"
    assert image_type_for("auto", "/cam/jpeg", ["sensor_msgs/msg/Image"]) == "raw"
    # a parameter forces it
    assert image_type_for("raw", "/cam/image_raw/compressed") == "raw"
    assert image_type_for("any", "/cam") == "any"


def _yuv422(rgb, order: str) -> bytes:
    """rgb (H, W, 3) as packed 4:2:2 bytes (BT.601 video range, as a UVC camera sends it; the chroma of each
    pixel pair's first pixel), in `order`."""
    import numpy as np

    r, g, b = (rgb[..., i].astype(np.float64) for i in range(3))
    y = 16 + (65.481 * r + 128.553 * g + 24.966 * b) / 255
    u = 128 + (-37.797 * r - 74.203 * g + 112.0 * b) / 255
    v = 128 + (112.0 * r - 93.786 * g - 18.214 * b) / 255
    y, u, v = (np.clip(np.round(a), 0, 255).astype(np.uint8) for a in (y, u, v))
    h, w = y.shape
    out = np.empty((h, w * 2), np.uint8)
    if order == "UYVY":
        out[:, 0::4], out[:, 1::2], out[:, 2::4] = u[:, 0::2], y, v[:, 0::2]
    else:  # YUYV
        out[:, 0::2], out[:, 1::4], out[:, 3::4] = y, u[:, 0::2], v[:, 0::2]
    return out.tobytes()


def test_alpha_and_yuv422_encodings_are_read_and_16_bit_and_depth_images_are_refused_by_name():
    import numpy as np

    from studio.runtime.node_image import FrameError, decode_raw

    rgb = np.zeros((4, 6, 3), np.uint8)
    rgb[:, :3] = (200, 40, 10)  # left half orange-red, right half blue, in pixel pairs
    rgb[:, 3:] = (10, 40, 200)
    rgb[:, 2:4] = (30, 180, 60)
    alpha = np.full((4, 6, 1), 77, np.uint8)
    rgba = np.concatenate([rgb, alpha], axis=2)
    bgra = np.concatenate([rgb[..., ::-1], alpha], axis=2)
    assert np.array_equal(decode_raw("rgba8", 4, 6, 24, rgba.tobytes()), rgb)
    assert np.array_equal(decode_raw("bgra8", 4, 6, 24, bgra.tobytes()), rgb)
    # rows padded past width (step > width × 4): the padding is not read
    padded = np.concatenate([bgra, np.zeros((4, 2, 4), np.uint8)], axis=1)
    assert np.array_equal(decode_raw("bgra8", 4, 6, 32, padded.tobytes()), rgb)
    # packed 4:2:2, ROS's yuv422 (UYVY) and YUYV: each pixel within a few levels of its colour
    for encoding, order in (("yuv422", "UYVY"), ("uyvy", "UYVY"), ("yuyv", "YUYV"), ("yuv422_yuy2", "YUYV")):
        got = decode_raw(encoding, 4, 6, 12, _yuv422(rgb, order))
        assert got.shape == (4, 6, 3) and got.dtype == np.uint8
        assert np.abs(got.astype(int) - rgb.astype(int)).max() <= 6, encoding
    # the three encodings read before read as before
    assert np.array_equal(decode_raw("bgr8", 4, 6, 18, rgb[..., ::-1].tobytes()), rgb)
    gray = decode_raw("mono8", 4, 6, 6, rgb[..., 1].tobytes())
    assert np.array_equal(gray, np.repeat(rgb[..., 1:2], 3, axis=2))
    with pytest.raises(FrameError, match="mono16 \\(16-bit grey\\) is not read") as err:
        decode_raw("mono16", 4, 6, 12, bytes(48))
    assert err.value.kind == "encoding mono16"
    for depth, size in (("16UC1", 2), ("32FC1", 4)):
        with pytest.raises(FrameError, match=f"{depth}: this is a depth image") as err:
            decode_raw(depth, 4, 6, 6 * size, bytes(24 * size))
        assert err.value.kind == f"encoding {depth}"
    with pytest.raises(FrameError, match="'bayer_rggb8' is not supported; publish one of .*rgba8.*yuv422"):
        decode_raw("bayer_rggb8", 4, 6, 6, bytes(24))
    with pytest.raises(FrameError, match="needs 96 bytes, got 95"):
        decode_raw("rgba8", 4, 6, 24, bytes(95))


def test_diagnostics_reflect_the_window_error_when_every_frame_failed_warn_when_some_did():
    now = [100.0]
    health = nh.Health(clock=lambda: now[0], window_s=2.0)
    for _ in range(3):  # good frames, then the camera switches to depth
        health.received()
        health.done(now[0], {})
        now[0] += 0.1
    assert health.node_status("/n").level == nh.OK
    for _ in range(4):
        health.received()
        health.fail("16UC1: this is a depth image", kind="encoding 16UC1")
        now[0] += 0.1
    health.fail("bad png", kind="compressed data")
    status = health.node_status("/n")
    assert status.level == nh.WARN and "5 of 8 frames of the last 2 s failed" in status.message
    assert status.value("failed in the last 2 s") == "4 × encoding 16UC1, 1 × compressed data"
    assert not health.all_failed()
    now[0] += 1.8  # the good frames have left the window: every frame in it failed
    status = health.node_status("/n")
    assert status.level == nh.ERROR and "every frame of the last 2 s failed" in status.message
    assert "this is a depth image" in status.message
    assert status.value("frames failed") == "5"
    assert health.all_failed()  # the last answered frame is more than a window old
    health.done(now[0], {})  # one good frame: not every frame failed any more
    assert not health.all_failed() and health.node_status("/n").level == nh.WARN


def test_gaps_in_the_header_stamps_count_the_frames_lost_in_transport():
    gaps = nh.StampGaps()
    t = 10.0
    for _ in range(8):  # 30 Hz
        assert gaps.stamp(t) == 0
        t += 1 / 30
    t += 2 / 30  # two frames never came
    assert gaps.stamp(t) == 2
    for _ in range(3):
        t += 1 / 30
        assert gaps.stamp(t) == 0
    assert gaps.stamp(t + 60.0) == 0  # a pause (a minute without frames), not 1800 lost
    assert gaps.stamp(5.0) == 0  # a bag played again from the start: starts afresh
    assert gaps.stamp(None) == 0 and gaps.lost == 2
    health = nh.Health()
    health.lost(7)
    assert health.node_status("/n").value("frames lost in transport (middleware)") == "7"


def test_failures_are_logged_once_per_kind_per_period_with_their_count():
    now = [0.0]
    th = nh.Throttle(period=10.0, clock=lambda: now[0])
    assert th.note("encoding 16UC1") == 1
    assert [th.note("encoding 16UC1") for _ in range(5)] == [None] * 5
    assert th.note("size") == 1  # another kind has its own line
    now[0] = 10.0
    assert th.note("encoding 16UC1") == 6  # the count since the last line


def _depth_image(t: float) -> SimpleNamespace:
    stamp = SimpleNamespace(sec=int(t), nanosec=int(round((t - int(t)) * 1e9)))
    return SimpleNamespace(
        header=SimpleNamespace(stamp=stamp, frame_id="cam"),
        encoding="16UC1",
        height=4,
        width=4,
        step=8,
        data=bytes(32),
    )


def test_a_window_of_failing_frames_forgets_the_state_and_the_error_lines_are_throttled(tiny_itr, tmp_path):
    path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    now = [100.0]
    log = Log()
    core = NodeCore(
        NodeSettings(recognizers=(str(path),), watch_files=False, health_window=1.0),
        "/t",
        log,
        clock=lambda: now[0],
    )
    for i in range(12):  # 0.8 s of closed frames at 15 Hz: past the dwell
        core.process(Incoming(_image(fr.door_frame(False, i), 10.0 + i / 15), "sensor_msgs/msg/Image", 0.0))
        now[0] += 1 / 15
    assert core.tracked.trackers["door"].state == "closed"
    assert core.check_window() == []
    for i in range(20):
        assert core.process(Incoming(_depth_image(11.0 + i / 15), "sensor_msgs/msg/Image", 0.0)) is None
        now[0] += 1 / 15
    assert core.check_window() == ["door"]  # the adapter publishes `unknown` on door/state
    assert core.tracked.trackers["door"].state is None
    assert core.check_window() == []  # once
    skipped = [ln for ln in log.lines if "skipped" in ln]
    assert len(skipped) == 1 and "this is a depth image" in skipped[0]
    frames = core.diagnostics()[0]
    assert frames.level == nh.ERROR and frames.value("failed in the last 1 s") == "15 × encoding 16UC1"


def test_tracking_changes_at_run_time_with_the_files_checks_and_outlives_a_reload(tiny_itr, tmp_path):
    path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    core = NodeCore(NodeSettings(recognizers=(str(path),), watch_files=False), "/t", Log())
    tracker = core.tracked.trackers["door"]
    assert core.set_tracking({"min_dwell": 0.25, "p_high": 0.8}) == (
        True,
        "tracking changed: min_dwell=0.25, p_high=0.8",
    )
    assert (tracker.settings.min_dwell_s, tracker.settings.p_high) == (0.25, 0.8)
    ok, reply = core.set_tracking({"p_high": 0.3, "min_dwell": 1.0})  # all or nothing
    assert not ok and "p_high must lie in [0.5, 1]" in reply and "nothing changed" in reply
    assert (tracker.settings.min_dwell_s, tracker.settings.p_high) == (0.25, 0.8)
    ok, reply = core.set_tracking({"threads": 2})
    assert not ok and "threads cannot change at run time" in reply
    # the reload reply names each recognizer once: unchanged, reloaded or refused
    assert core.reload() == (True, "door: unchanged")
    path.write_text('{"schema_version": 3')
    ok, reply = core.reload()
    assert not ok and reply.startswith("door: refused, the old recognizer keeps running (")
    fr.build_recognizer(tiny_itr, path, name_states=("closed", "open"))
    assert core.reload() == (True, "door: reloaded")
    assert core.tracked.trackers["door"].settings.min_dwell_s == 0.25  # the live value holds
    assert core.set_tracking({"min_dwell": None})[0]  # back to the file's own
    assert core.tracked.trackers["door"].settings.min_dwell_s == 0.5


def test_results_carry_one_probability_per_state(tiny_itr, tmp_path):
    from studio.runtime.node_outputs import state_probs
    from studio.runtime.predict import Prediction

    calibrated = Prediction("open", 1, 0.3, 0.1, p=0.75)
    assert state_probs(calibrated, ("open", "closed")) == (("open", 0.75), ("closed", 0.25))
    assert state_probs(Prediction("closed", -1, 0.1, -0.1), ("open", "closed")) == (
        ("open", 0.0),
        ("closed", 1.0),
    )
    # a K-state Prediction's own probabilities, as issue 27 adds them
    k3 = SimpleNamespace(probs={"red": 0.2, "yellow": 0.7, "green": 0.1}, p=None, unsure=False, label=1)
    assert state_probs(k3, ("red", "yellow", "green")) == (("red", 0.2), ("yellow", 0.7), ("green", 0.1))
    path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    core = NodeCore(NodeSettings(recognizers=(str(path),), watch_files=False), "/t", Log())
    out = core.process(Incoming(_image(fr.door_frame(True, 1), 10.0), "sensor_msgs/msg/Image", 0.0))
    values = dict(out.result_statuses()[0].values)
    assert (values["p[open]"], values["p[closed]"]) == ("1.0", "0.0")


def _continuous_copy(tmp_path):
    import shutil
    from pathlib import Path

    path = tmp_path / "opening.json"
    shutil.copyfile(Path(__file__).resolve().parent / "golden" / "tiny-itr-door-continuous.json", path)
    return path


def _door_change():
    """The continuous golden's frames: closed (progress 0) five times, then open (progress 1) eight times."""
    from tests.test_golden import images

    im = images()
    return [im["frame-4"]] * 5 + [im["frame-2"]] * 8


def test_a_continuous_recognizer_publishes_progress_every_frame_and_its_events(tiny_itr, tmp_path):
    """Issue 28 point 3: the node core keeps a ProgressTracker per continuous recognizer beside the discrete
    ones: every frame's Outputs carry its tracked progress (what ~NAME/progress publishes) and the events it fired
    (started / halfway / done, backdated as the tracker does), the same values as `Recognizer.predict` fed to a
    ProgressTracker in process; ~results carry progress; ~summary the events; the discrete door beside it answers
    as it does alone; reset and a live ema_alpha reach the progress tracker."""
    from studio.runtime import Recognizer
    from studio.runtime.progress import ProgressTracker

    cont = _continuous_copy(tmp_path)
    door = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    core = NodeCore(NodeSettings(recognizers=(str(door), str(cont)), watch_files=False), "/t", Log())
    assert core.continuous == {"opening"} and set(core.topics) == {"door", "opening"}
    frames = _door_change()
    stamps = [50.0 + i / 15 for i in range(len(frames))]
    outs = [
        core.process(Incoming(_image(f, t), "sensor_msgs/msg/Image", 0.0))
        for f, t in zip(frames, stamps, strict=True)
    ]
    rec = Recognizer.load(cont, scorer=tiny_itr)
    tracker = ProgressTracker.for_recognizer(rec)
    assert [o.t for o in outs] == pytest.approx(stamps, abs=1e-9)  # the image's stamps (to the nanosecond)
    ts = [o.t for o in outs]
    want = [
        tracker.update(t, rec.predict(f).level, i) for i, (f, t) in enumerate(zip(frames, ts, strict=True))
    ]
    assert [o.progress[0].progress for o in outs] == pytest.approx([w.progress for w in want], abs=1e-9)
    assert [o.progress[0].progress for o in outs][0] == 0.0 and outs[-1].progress[0].progress > 0.9
    fired = [(e.name, e.t, e.frame) for o in outs for e in o.progress[0].events]
    assert fired == [(e.name, e.t, e.frame) for w in want for e in w.events]
    assert [n for n, _, _ in fired] == ["started", "halfway", "done"]
    # ~results: the discrete door first, then the progress status with the image's frame_id
    statuses = outs[-1].result_statuses()
    assert [s.name for s in statuses] == ["door", "opening"]
    vals = dict(statuses[1].values)
    assert float(vals["progress"]) == pytest.approx(want[-1].progress) and statuses[1].hardware_id == "cam"
    assert outs[-1].results[0].name == "door" and len(outs[-1].results) == 1
    # the summary of a frame that fired an event names the events; one that fired none is None
    import json

    with_event = [o for o in outs if o.progress[0].events]
    doc = json.loads(with_event[-1].summary)["recognizers"]["opening"]
    assert set(doc["events"]) == {"started", "halfway", "done"} and doc["last_event"] == "done"
    assert all(o.summary is None for o in outs if not o.progress[0].events and not o.events)
    # diagnostics: one status per recognizer, the continuous one's message its last event
    diag = {s.name: s for s in core.diagnostics()}
    assert diag["/t: opening"].message.endswith("done") or "done" in diag["/t: opening"].message
    # live ema_alpha reaches the progress tracker; reset forgets the progress
    ok, _ = core.set_tracking({"ema_alpha": 0.25})
    assert ok and core._loaded["opening"].tracker.ema_alpha == 0.25
    assert core.set_tracking({"ema_alpha": None})[0] and core._loaded["opening"].tracker.ema_alpha == 0.5
    core.reset()
    assert json.loads(core.summary_json())["recognizers"]["opening"]["progress"] is None


def test_a_node_of_continuous_recognizers_only_and_a_form_change_refused_on_reload(tiny_itr, tmp_path):
    cont = _continuous_copy(tmp_path)
    core = NodeCore(NodeSettings(recognizers=(str(cont),), watch_files=False), "/t", Log())
    frames = _door_change()
    outs = [
        core.process(Incoming(_image(f, 5.0 + i), "sensor_msgs/msg/Image", 0.0)) for i, f in enumerate(frames)
    ]
    assert [o.frame for o in outs] == list(range(len(frames))) and all(o.results == () for o in outs)
    assert outs[-1].progress[0].progress > 0.9
    # time going back (a bag in a loop) restarts the progress too
    back = core.process(Incoming(_image(frames[0], 1.0), "sensor_msgs/msg/Image", 0.0))
    assert back.progress[0].progress == 0.0
    # a discrete file written over the continuous one: refused, the continuous recognizer keeps running
    fr.build_recognizer(tiny_itr, cont)
    ok, reply = core.reload()
    assert not ok and "was a continuous recognizer and is now a discrete one" in reply
    assert core.process(Incoming(_image(frames[-1], 2.0), "sensor_msgs/msg/Image", 0.0)).progress
