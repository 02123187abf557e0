"""studio.runtime.tracker on planted prediction streams: smoothing, hysteresis, dwell, unsure frames, backdating.

Planted Predictions (not a model): the tracker's arithmetic is what is tested here; tests/test_watch.py runs it
behind real recognizers on real decoded frames.
"""

from __future__ import annotations

import pytest

from studio.runtime import Prediction
from studio.runtime.tracker import StateTracker, TrackerSettings, TrackingError, frame_p

FPS = 10.0


def pred(label: int, p: float | None = None, unsure: bool = False) -> Prediction:
    state = "unsure" if unsure else ("open" if label == 1 else "closed")
    return Prediction(state, label, float(label), float(label), p=p, unsure=unsure)


def ps_preds(ps: list[float]) -> list[Prediction]:
    """Calibrated frames, none unsure (a recognizer whose band is narrower than every |p − 0.5| here)."""
    return [pred(1 if p > 0.5 else -1, p=p) for p in ps]


def feed(tracker: StateTracker, preds: list[Prediction]) -> list:
    events = []
    for i, pr in enumerate(preds):
        ev = tracker.update(i / FPS, pr)
        if ev is not None:
            events.append(ev)
    return events


def labels(seq: str) -> list[Prediction]:
    """'c' closed, 'o' open, 'u' unsure (label closed, so a tracker that used it would see closed)."""
    return [pred(1) if ch == "o" else pred(-1, unsure=True) if ch == "u" else pred(-1) for ch in seq]


def test_settings_defaults_document_and_overrides():
    assert TrackerSettings() == TrackerSettings(ema_alpha=0.5, p_high=0.6, p_low=0.4, min_dwell_s=0.5)
    doc = {"tracking": {"min_dwell_s": 2.0, "p_high": 0.7}}
    s = TrackerSettings.from_document(doc)
    assert (s.min_dwell_s, s.p_high, s.p_low) == (2.0, 0.7, 0.4)
    s = TrackerSettings.from_document(doc, min_dwell_s=0.25, p_low=None)  # None: not overridden
    assert (s.min_dwell_s, s.p_high, s.p_low) == (0.25, 0.7, 0.4)
    assert TrackerSettings.from_document({}) == TrackerSettings()


@pytest.mark.parametrize(
    ("doc", "words"),
    [
        ({"tracking": {"p_low": 0.7}}, r"'p_low' must lie in \[0, 0.5\], not 0.7"),
        ({"tracking": {"p_high": 0.45}}, r"'p_high' must lie in \[0.5, 1\], not 0.45"),
        ({"tracking": {"p_low": 0.55, "p_high": 0.9}}, r"'p_low' must lie in \[0, 0.5\]"),
        ({"tracking": {"ema_alpha": 0}}, "ema_alpha"),
        ({"tracking": {"min_dwell_s": -1}}, "min_dwell_s"),
        ({"tracking": {"dwell": 1}}, "unknown key 'dwell'"),
        ({"tracking": {"p_high": "high"}}, "finite number"),
        ({"tracking": [1]}, "must be an object"),
    ],
)
def test_bad_settings_are_refused_by_name(doc, words):
    with pytest.raises(TrackingError, match=words):
        TrackerSettings.from_document(doc)


def test_frame_p_uses_calibration_else_the_label_and_skips_unsure():
    assert frame_p(pred(1)) == 1.0 and frame_p(pred(-1)) == 0.0
    assert frame_p(pred(-1, p=0.3)) == 0.3
    assert frame_p(pred(1, p=0.9, unsure=True)) is None


def test_labels_only_flips_shorter_than_the_dwell_make_no_event_and_the_change_is_backdated():
    seq = "cccccc" + "oo" + "cccccc" + "oooooooo" + "cc" + "oooooo"  # change at frame 14
    tr = StateTracker(("open", "closed"))
    events = feed(tr, labels(seq))
    assert [(e.previous, e.state, e.frame) for e in events] == [(None, "closed", 0), ("closed", "open", 14)]
    change = events[1]
    assert change.t == pytest.approx(1.4)
    # the smoothed p (α = 0.5) crosses 0.6 at frame 15: the dwell counts from there, 0.5 s at 10 fps
    assert change.confirmed_frame == 20
    assert [e["frame"] for e in change.evidence][:3] == [14, 15, 16]
    assert tr.state == "open" and tr.since == pytest.approx(1.4)


def test_unsure_frames_never_flip_the_state_nor_break_a_run():
    tr = StateTracker(("open", "closed"))
    events = feed(tr, labels("cccccc" + "u" * 20))
    assert [e.state for e in events] == ["closed"] and tr.state == "closed"
    # unsure frames in the middle of a run: the run goes on (backdated to its first frame) but they hold no time:
    # crossing at 7, held 7→8 and 10→14 = 0.5 s; the 0.2 s from the unsure frame 8 to frame 10 does not count
    tr = StateTracker(("open", "closed"))
    events = feed(tr, labels("cccccc" + "oouuoooooo"))
    assert [(e.state, e.frame, e.confirmed_frame) for e in events] == [("closed", 0, 5), ("open", 6, 14)]
    tr = StateTracker(("open", "closed"))
    assert [e.state for e in feed(tr, labels("cccccc" + "oouuoooo"))] == ["closed"]  # one frame short


def test_hysteresis_with_calibrated_p_holds_the_state_inside_the_band():
    tr = StateTracker(("open", "closed"), TrackerSettings(ema_alpha=1.0, min_dwell_s=0.0))
    ps = [0.9, 0.8, 0.55, 0.45, 0.41, 0.55, 0.39, 0.35, 0.5, 0.59, 0.61, 0.7]
    events = feed(tr, ps_preds(ps))
    # open on the second frame (MIN_FRAMES = 2, no dwell); 0.55…0.41 stay open (> p_low); 0.39, 0.35 close;
    # 0.5, 0.59 stay closed (< p_high); 0.61, 0.7 open, backdated to 0.61: 0.59 only leaned open
    assert [(e.state, e.frame, e.confirmed_frame) for e in events] == [
        ("open", 0, 1),
        ("closed", 6, 7),
        ("open", 10, 11),
    ]


def test_a_smoothed_p_needs_several_frames_and_a_single_outlier_does_nothing():
    s = TrackerSettings(ema_alpha=0.3, min_dwell_s=0.0)
    tr = StateTracker(("open", "closed"), s)
    ps = [0.1] * 5 + [0.95] + [0.1] * 3 + [0.9] * 6
    events = feed(tr, ps_preds(ps))
    assert [e.state for e in events] == ["closed", "open"]
    # smoothed: 0.40 at frame 9, 0.55, then 0.66 at frame 11 (the crossing); the second frame past it confirms,
    # backdated to frame 9, the first of the frames in a row past 0.6 on their own
    assert (events[1].frame, events[1].confirmed_frame) == (9, 12)


def test_timestamps_must_not_go_back():
    tr = StateTracker(("open", "closed"))
    tr.update(1.0, pred(1))
    with pytest.raises(ValueError, match="back in time"):
        tr.update(0.5, pred(1))
    tr.reset()  # what the ROS node does when the clock jumps back: the state is forgotten, time starts again
    assert tr.state is None and tr.smoothed is None
    assert [e.state for e in feed(tr, labels("cccccc"))] == ["closed"]


def test_the_glitch_after_weak_frames_of_issue_22_makes_no_event():
    """0.45 for 10 s sits inside the hysteresis band (the state stays open); one frame at 0.10 then pulls the
    smoothed p below 0.4 for one frame. Before: closed@1.0 (backdated 10 s), confirmed at once, open again 0.5 s
    later. Now the dwell starts at the crossing and the next frame (0.95) ends the run."""
    ps = [0.95] * 10 + [0.45] * 100 + [0.10] + [0.95] * 10
    tr = StateTracker(("open", "closed"))
    events = feed(tr, ps_preds(ps))
    assert [(e.state, e.frame) for e in events] == [("open", 0)]
    assert tr.state == "open" and tr.since == 0.0
    # the same weak frames, then a real change: it is stamped at the first frame past 0.4, not 10 s back
    tr = StateTracker(("open", "closed"))
    events = feed(tr, ps_preds([0.95] * 10 + [0.45] * 100 + [0.10] * 10))
    assert [(e.state, e.frame) for e in events] == [("open", 0), ("closed", 110)]
    assert events[1].confirmed_frame == 115 and events[1].evidence[0]["frame"] == 110


def test_two_answered_frames_and_5_s_of_unsure_frames_confirm_nothing():
    tr = StateTracker(("open", "closed"))
    events = feed(tr, labels("cccccc" + "oo" + "u" * 50 + "o"))
    assert [e.state for e in events] == ["closed"] and tr.state == "closed"
    assert tr.pending_frame == 6  # the run is still open (unsure frames do not break it)
    # it crossed at frame 7 and held 7→8 (0.1 s) before the gap, then 58→62: confirmed on the fifth frame after it
    more = feed_from(tr, labels("oooo"), start=len("cccccc" + "oo" + "u" * 50 + "o"))
    assert [(e.state, e.frame, e.confirmed_frame) for e in more] == [("open", 6, 62)]


def feed_from(tracker: StateTracker, preds: list[Prediction], start: int) -> list:
    out = [tracker.update((start + i) / FPS, p, start + i) for i, p in enumerate(preds)]
    return [e for e in out if e is not None]


@pytest.mark.parametrize(
    ("ps", "expected"),
    [
        ([0.6, 0.6], [("open", 0, 1)]),  # exactly p_high enters the positive state
        ([0.5999, 0.5999, 0.5999], []),  # just below: inside the band, no state yet
        ([0.4, 0.4], [("closed", 0, 1)]),  # exactly p_low enters the negative state
        ([0.4001, 0.4001, 0.4001], []),
        ([0.9, 0.9, 0.4, 0.4], [("open", 0, 1), ("closed", 2, 3)]),  # leaving at exactly p_low
        ([0.1, 0.1, 0.6, 0.6], [("closed", 0, 1), ("open", 2, 3)]),
        ([0.9, 0.9, 0.4001, 0.4001], [("open", 0, 1)]),
        ([0.9], []),  # one frame never settles a state, even with no dwell (MIN_FRAMES)
    ],
)
def test_the_thresholds_exact_edges(ps, expected):
    tr = StateTracker(("open", "closed"), TrackerSettings(ema_alpha=1.0, min_dwell_s=0.0))
    assert [(e.state, e.frame, e.confirmed_frame) for e in feed(tr, ps_preds(ps))] == expected


def test_the_dwell_is_met_exactly_at_min_dwell_s_and_not_a_frame_before():
    for dwell, confirmed in ((0.5, 5), (0.3, 3), (0.45, 5), (0.1, 1)):
        tr = StateTracker(("open", "closed"), TrackerSettings(ema_alpha=1.0, min_dwell_s=dwell))
        events = feed(tr, ps_preds([0.9] * 10))
        assert [(e.frame, e.confirmed_frame) for e in events] == [(0, confirmed)], dwell
        assert events[0].confirmed_t == pytest.approx(confirmed / FPS)


def test_an_unsure_frame_inside_a_pending_run_neither_ends_it_nor_holds_time():
    s = TrackerSettings(ema_alpha=1.0, min_dwell_s=0.3)
    tr = StateTracker(("open", "closed"), s)
    ps = [0.1] * 5 + [0.9, 0.9]
    events = feed(tr, ps_preds(ps) + [pred(-1, p=0.1, unsure=True)] * 3 + ps_preds([0.9, 0.9]))
    # held: 5→6, 6→7 (to the unsure frame), then 10→11: 0.3 s at frame 11; the unsure 7→10 is not held
    assert [(e.state, e.frame, e.confirmed_frame) for e in events] == [("closed", 0, 3), ("open", 5, 11)]


def test_a_frame_that_says_the_state_again_ends_the_run():
    s = TrackerSettings(ema_alpha=0.2, min_dwell_s=0.5)
    tr = StateTracker(("open", "closed"), s)
    # open; closed frames pull the smoothed p below 0.4 at frame 11; one frame at 0.55 (open) at frame 16 ends that
    # run although the smoothed p stays below 0.4 (0.23), so the dwell starts again at frame 17: without that
    # rule the run would have held 0.5 s at frame 16 and closed there, backdated to 11
    ps = [0.9] * 8 + [0.0] * 8 + [0.55] + [0.0] * 6
    events = feed(tr, ps_preds(ps))
    assert [(e.state, e.frame, e.confirmed_frame) for e in events] == [("open", 0, 5), ("closed", 17, 22)]


def test_a_frame_exactly_at_one_half_neither_counts_nor_ends_a_run():
    s = TrackerSettings(ema_alpha=1.0, p_high=0.5, p_low=0.4, min_dwell_s=0.0)
    tr = StateTracker(("open", "closed"), s)
    # 0.5 keeps the smoothed p at p_high (the run goes on) but is no frame of the open side: one frame is not two
    assert [(e.state, e.confirmed_frame) for e in feed(tr, ps_preds([0.1, 0.1, 0.9, 0.5]))] == [("closed", 1)]
    assert tr.pending_frame == 2
    event = tr.update(0.4, ps_preds([0.9])[0], 4)
    assert event is not None and (event.state, event.frame, event.confirmed_frame) == ("open", 2, 4)


def test_overrides_are_checked_as_the_file_is():
    with pytest.raises(TrackingError, match=r"'p_high' must lie in \[0.5, 1\], not 0.45"):
        TrackerSettings(p_high=0.45)
    with pytest.raises(TrackingError, match=r"'p_low' must lie in \[0, 0.5\], not 0.55"):
        TrackerSettings.from_document({}, p_low=0.55)
    with pytest.raises(TrackingError, match=r"'ema_alpha' must lie in \(0, 1\]"):
        TrackerSettings(ema_alpha=1.5)
    assert TrackerSettings(p_high=0.5, p_low=0.5).p_high == 0.5  # the band may be empty


@pytest.mark.parametrize(
    ("flag", "value", "message"),
    [
        ("--p-high", "0.45", r"--p-high must lie in \[0.5, 1\], not 0.45"),
        ("--p-low", "0.7", r"--p-low must lie in \[0, 0.5\], not 0.7"),
        ("--ema-alpha", "0", r"--ema-alpha must lie in \(0, 1\]"),
        ("--min-dwell", "-1", r"--min-dwell must lie in \[0, ∞\)"),
    ],
)
def test_watch_and_ros1_refuse_a_bad_override_before_any_model_work(flag, value, message, capsys, tmp_path):
    import re

    from studio.cli import main

    missing = str(tmp_path / "no-such-recognizer.json")  # never opened: the override is refused first
    for command in (
        ["watch", missing, "--source", str(tmp_path)],
        ["ros1", missing, "--image-topic", "/cam"],
    ):
        assert main([*command, flag, value]) == 2
        err = capsys.readouterr().err
        assert re.search(message, err), err
        assert "no-such-recognizer" not in err


def test_a_ros_nodes_settings_refuse_a_bad_tracking_parameter():
    """ROS parameters win over flags (studio.runtime.node_options): they are checked as the file's `tracking` is."""
    from studio.runtime.node_options import NodeOptionError, NodeSettings

    assert NodeSettings(recognizers=("door.json",), p_high=0.7).p_high == 0.7
    with pytest.raises(NodeOptionError, match=r"p_high must lie in \[0.5, 1\], not 0.45"):
        NodeSettings(recognizers=("door.json",), p_high=0.45)
    with pytest.raises(NodeOptionError, match=r"min_dwell must lie in \[0, ∞\), not -1"):
        NodeSettings(recognizers=("door.json",), min_dwell=-1.0)
