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
        ({"tracking": {"p_low": 0.7}}, "p_low ≤ p_high"),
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
    seq = "cccccc" + "oo" + "cccccc" + "oooooo" + "cc" + "oooooo"  # change at frame 14
    tr = StateTracker(("open", "closed"))
    events = feed(tr, labels(seq))
    assert [(e.previous, e.state, e.frame) for e in events] == [(None, "closed", 0), ("closed", "open", 14)]
    change = events[1]
    assert change.t == pytest.approx(1.4)
    assert change.confirmed_frame == 19  # 0.5 s of dwell at 10 frames per second
    assert [e["frame"] for e in change.evidence][:3] == [14, 15, 16]
    assert tr.state == "open" and tr.since == pytest.approx(1.4)


def test_unsure_frames_never_flip_the_state_nor_break_a_run():
    tr = StateTracker(("open", "closed"))
    events = feed(tr, labels("cccccc" + "u" * 20))
    assert [e.state for e in events] == ["closed"] and tr.state == "closed"
    # unsure frames in the middle of a run: the run still counts from its first frame
    tr = StateTracker(("open", "closed"))
    events = feed(tr, labels("cccccc" + "oouuoooo"))
    assert [(e.state, e.frame) for e in events] == [("closed", 0), ("open", 6)]


def test_hysteresis_with_calibrated_p_holds_the_state_inside_the_band():
    tr = StateTracker(("open", "closed"), TrackerSettings(ema_alpha=1.0, min_dwell_s=0.0))
    ps = [0.9, 0.55, 0.45, 0.41, 0.55, 0.39, 0.5, 0.59, 0.61]
    events = feed(tr, [pred(1 if p > 0.5 else -1, p=p) for p in ps])
    # open at once; 0.55…0.41 stay open (> p_low); 0.39 closes; 0.5, 0.59 stay closed (< p_high); 0.61 opens,
    # backdated to 0.59, the first of the frames in a row whose own verdict is open
    assert [(e.state, e.frame, e.confirmed_frame) for e in events] == [
        ("open", 0, 0),
        ("closed", 5, 5),
        ("open", 7, 8),
    ]


def test_a_smoothed_p_needs_several_frames_and_a_single_outlier_does_nothing():
    s = TrackerSettings(ema_alpha=0.3, min_dwell_s=0.0)
    tr = StateTracker(("open", "closed"), s)
    ps = [0.1] * 5 + [0.95] + [0.1] * 3 + [0.9] * 6
    events = feed(tr, [pred(1 if p > 0.5 else -1, p=p) for p in ps])
    assert [e.state for e in events] == ["closed", "open"]
    # smoothed: 0.1 → … ; the open run of raw verdicts began at frame 9, the average crossed 0.6 later
    assert events[1].frame == 9 and events[1].confirmed_frame > 9


def test_timestamps_must_not_go_back():
    tr = StateTracker(("open", "closed"))
    tr.update(1.0, pred(1))
    with pytest.raises(ValueError, match="back in time"):
        tr.update(0.5, pred(1))
    tr.reset()  # what the ROS node does when the clock jumps back: the state is forgotten, time starts again
    assert tr.state is None and tr.smoothed is None
    assert [e.state for e in feed(tr, labels("cccccc"))] == ["closed"]
