"""The ROS node core's rules that a hand-made mutation sample found untested (issue 33 §1), each on the real
NodeCore with the door recognizer of tests/fixtures_robot.py, no middleware: what a bag played in a loop, an
unsure frame, a reload and a file swapped mid-load must do, and what the names and the diagnostics say."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from studio import decision as dec
from studio import recognizer as rec
from studio.runtime import node as node_mod
from studio.runtime.node import NodeCore, topic_name
from studio.runtime.node_options import NodeSettings
from studio.runtime.node_outputs import Incoming, nan_or
from tests import fixtures_models
from tests import fixtures_robot as fr

tiny_itr = fixtures_models.tiny_itr
RAW = "sensor_msgs/msg/Image"


from tests.test_node_core import Log, _image  # noqa: E402  (one fake log and image for both files)


def _core(path: Path) -> tuple[NodeCore, Log]:
    log = Log()
    return NodeCore(NodeSettings(recognizers=(str(path),), watch_files=False), "/t", log), log


def _frame(core: NodeCore, is_open: bool, t: float, index: int = 0):
    return core.process(Incoming(_image(fr.door_frame(is_open, index), t), RAW, 0.0))


def _calibrated(scorer, path: Path, half_width: float, coverage: float) -> Path:
    """The door recognizer with a calibration and a band (a band needs one), as tuning would write them."""
    doc = json.loads(fr.build_recognizer(scorer, path).read_text())
    doc["calibration"] = dec.Calibration(1.0, n=20).to_json()
    doc["abstain"] = dec.Abstain(
        half_width, met=False, error=0.0, coverage=coverage, n=20, bound=0.2, confidence=0.9
    ).to_json()
    return rec.save(doc, path)


def test_a_stamp_that_goes_back_restarts_tracking_instead_of_dropping_every_later_frame(tiny_itr, tmp_path):
    core, log = _core(fr.build_recognizer(tiny_itr, tmp_path / "door.json"))
    outs = [_frame(core, True, 10.0 + i / 10, i) for i in range(8)]  # open long enough to settle
    assert all(o is not None for o in outs) and core.tracked.trackers["door"].state == "open"
    # the bag starts again from its first stamp
    again = [_frame(core, False, 10.0 + i / 10, 100 + i) for i in range(8)]
    assert all(o is not None for o in again), "frames after the loop were dropped as 'back in time'"
    assert any("time went back" in line for line in log.lines)
    assert core.tracked.trackers["door"].state == "closed"  # tracked afresh, from the replayed frames
    assert core.health.failed == 0


def test_an_unsure_frame_publishes_nan_not_zero_on_the_probability_topic(tiny_itr, tmp_path):
    core, _ = _core(_calibrated(tiny_itr, tmp_path / "door.json", half_width=0.5, coverage=0.0))
    out = _frame(core, True, 10.0)
    (result,) = out.results
    assert result.prediction.unsure and result.p is None
    assert math.isnan(nan_or(result.p)), "an unsure frame read as p = 0.0 would say 'closed'"
    assert nan_or(0.0) == 0.0 and nan_or(0.75) == 0.75
    assert dict(out.result_statuses()[0].values)["p"] == "nan"


def test_a_reload_keeps_counting_frames_from_where_it_was(tiny_itr, tmp_path):
    path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    core, _ = _core(path)
    for i in range(3):
        _frame(core, False, 10.0 + i / 10, i)
    doc = json.loads(path.read_text())
    doc["tracking"] = {"min_dwell_s": 0.3}  # another file: a real reload
    rec.save(doc, path)
    ok, message = core.reload(reason="test")
    assert ok and "door: reloaded" in message
    assert json.loads(core.summary_json())["frames"] == 3
    assert _frame(core, False, 10.5, 3).frame == 3, "the frame counter started again at 0 after a reload"


def test_a_file_changed_while_it_loads_is_refused_and_the_old_one_keeps_running(
    tiny_itr, tmp_path, monkeypatch
):
    path = fr.build_recognizer(tiny_itr, tmp_path / "door.json")
    core, log = _core(path)
    old = core._loaded["door"].recognizer
    doc = json.loads(path.read_text())
    doc["tracking"] = {"min_dwell_s": 0.3}
    rec.save(doc, path)  # the change the reload reads ...
    real_load = node_mod.Recognizer.load
    later = dict(doc, tracking={"min_dwell_s": 0.4})

    def load_then_written_again(p, **kw):  # ... and a writer that is not done with it yet
        out = real_load(p, **kw)
        rec.save(later, path)
        return out

    monkeypatch.setattr(node_mod.Recognizer, "load", load_then_written_again)
    ok, message = core.reload(reason="test")
    assert not ok and "changed while it was loading" in message
    assert core._loaded["door"].recognizer is old
    assert "reload refused" in core.health.recognizer("door").error
    assert any("old recognizer keeps running" in line for line in log.lines)


@pytest.mark.parametrize(
    "name, topic",
    [("2door", "r_2door"), ("9", "r_9"), ("door-2", "door_2"), ("door", "door"), ("", "recognizer")],
)
def test_a_name_starting_with_a_digit_becomes_a_legal_ros_name(name, topic):
    assert topic_name(name) == topic


def test_a_recognizer_file_named_with_a_leading_digit_publishes_under_a_legal_name(tiny_itr, tmp_path):
    core, _ = _core(fr.build_recognizer(tiny_itr, tmp_path / "3rd-door.json"))
    assert core.topics == {"3rd-door": "r_3rd_door"}


def test_diagnostics_expect_the_unsure_share_the_band_left_at_tuning(tiny_itr, tmp_path):
    core, _ = _core(_calibrated(tiny_itr, tmp_path / "door.json", half_width=0.05, coverage=0.8))
    assert core.health.recognizer("door").expected_unsure == pytest.approx(0.2)
    status = next(s for s in core.diagnostics() if s.name.endswith("door"))
    assert dict(status.values)["unsure share expected"] == "0.200"
    plain, _ = _core(fr.build_recognizer(tiny_itr, tmp_path / "plain" / "door.json"))
    assert plain.health.recognizer("door").expected_unsure == 0.0  # no band: never unsure by design


def test_the_no_frame_warning_comes_at_five_seconds():
    from studio.runtime import node_health as nh

    now = [0.0]
    health = nh.Health(clock=lambda: now[0])
    health.received()
    now[0] = 4.99
    assert health.node_status("/n").level == nh.OK
    now[0] = 5.0  # the documented figure itself, not the constant: "no frame for 5 s"
    assert health.node_status("/n").level == nh.WARN


def test_a_few_unsure_frames_at_start_up_do_not_warn():
    from studio.runtime import node_health as nh

    health = nh.Health()
    rec_health = health.recognizer("door")
    for _ in range(19):  # all unsure, but fewer than the 20 frames a rate needs
        rec_health.unsure.append(True)
    assert health.recognizer_status("/n", "door", "open", ()).level == nh.OK
    rec_health.unsure.append(True)
    assert health.recognizer_status("/n", "door", "open", ()).level == nh.WARN
