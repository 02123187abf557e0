"""Temporal fusion: a debounced state per recognizer over a stream of frames, and the events where it changes.

A robot sees a stream, not a photo: single frames flicker, a door swings through half-open, people walk past. A
`StateTracker` smooths each frame's probability p over time (an exponential moving average over the answered
frames), compares it with two thresholds (hysteresis: entering the positive state needs the smoothed p ≥ p_high,
leaving it needs ≤ p_low, so noise around one threshold cannot make the state chatter) and asks the new side to
hold before it changes the state.

The dwell rule (what "a new state must hold" means):

- A challenge (a run) begins at the frame where the *smoothed* p crosses into the new state's side (≤ p_low for the
  negative state, ≥ p_high for the positive one), never earlier: frames inside the hysteresis band are no evidence
  for a change, however many there are.
- The run goes on while every answered frame keeps the smoothed p on the new side *and* its own p is not on the old
  state's side of 0.5. One frame that says the old state again ends the run, so a single glitch frame can start a
  run but never finish one (its successor, back on the old side, ends it).
- The change is confirmed when the run holds at least `MIN_FRAMES` answered frames whose own p is past the new
  state's threshold (≥ p_high, ≤ p_low) and `min_dwell_s` seconds of their held time. A frame inside the band
  (that only leans the new way) keeps a run going but earns it neither a frame nor time, so a glitch frame whose
  jump carried the smoothed p across cannot be completed by the weak frames after it. Held time is credited per
  such frame, from that frame to the next frame fed (answered or not): an unsure frame neither counts as time held
  nor ends the run, so two answered frames, 5 s of unsure frames and one more answered frame hold 0.2 s at 10 fps,
  not 5 s.
- Unsure frames (the recognizer abstained) never move the average and never flip the state.

The reported `t` / `frame` are backdated to the first frame of the evidence: the first of the answered frames in a
row, up to the crossing, whose *own* p is past the new state's threshold (≤ p_low or ≥ p_high), i.e. frames that
each would have entered the state alone. The door opened when it opened, not half a second later; frames that only
leaned that way (inside the band) are not claimed as the state. `confirmed_t` is where the dwell was met. The event
carries the evidence frames (frame, t, p, smoothed).

Where p comes from: a calibrated recognizer's `Prediction.p`; a recognizer without calibration has p None, and
then the frame's label stands for it (1.0 for the positive state, 0.0 for the negative one), so the average is the
recent share of positive frames. See `frame_p`.

Parameters come from the recognizer document's optional `tracking` object (the field names of `TrackerSettings`),
else the defaults; the caller may override any of them, and every value is checked against the same ranges the
recognizer file's validation uses (studio.recognizer.format.TRACKING_FIELDS).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields
from typing import Any

import numpy as np

from studio.recognizer.format import TRACKING_FIELDS
from studio.runtime.predict import Prediction, RecognizerSet

#: The most evidence frames an event keeps (the first ones of the run: where the change began).
MAX_EVIDENCE = 64
#: Timestamps are floats (i / fps): 1.9 − 1.4 is 0.4999…, which must meet a 0.5 s dwell.
DWELL_SLACK_S = 1e-6
#: The fewest answered frames of the new state's side that confirm a change, whatever min_dwell_s says: one frame
#: alone never changes the state (a stream that drops frames could credit one frame with seconds of held time).
MIN_FRAMES = 2


class TrackingError(ValueError):
    """Tracker settings that cannot work; the message names the field and what it must be."""


def check_setting(name: str, value: Any, label: str | None = None) -> None:
    """TrackingError unless `value` is a finite number in the range the recognizer file allows for `name`
    (TRACKING_FIELDS): the same rule for a file's `tracking` block, a TrackerSettings and a command-line override.
    `label` is how the message names it (default: tracking field 'name'; the CLI passes its flag)."""
    if name not in TRACKING_FIELDS:
        raise TrackingError(f"unknown tracker setting {name!r}; known: {', '.join(TRACKING_FIELDS)}")
    what = label or f"tracking field {name!r}"
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise TrackingError(f"{what} must be a finite number, not {value!r}")
    low, inclusive, high = TRACKING_FIELDS[name]
    if not ((value >= low if inclusive else value > low) and value <= high):
        span = f"{'[' if inclusive else '('}{low:g}, {high:g}]".replace("inf]", "∞)")
        why = {
            "p_high": ": entering the positive state needs p above one half",
            "p_low": ": entering the negative state needs p below one half",
        }.get(name, "")
        raise TrackingError(f"{what} must lie in {span}, not {value}{why}")


@dataclass(frozen=True)
class TrackerSettings:
    """ema_alpha: weight of the newest frame in the moving average of p (1: no smoothing).
    p_high / p_low: the smoothed p needed to enter the positive / the negative state (hysteresis band between);
    p_high ≥ 0.5 ≥ p_low, as the recognizer file requires, so a state is never entered against its own side.
    min_dwell_s: how long (source time, seconds, of answered frames) the new side must hold before the state
    changes; at least MIN_FRAMES answered frames are needed too (see the module docstring).
    """

    ema_alpha: float = 0.5
    p_high: float = 0.6
    p_low: float = 0.4
    min_dwell_s: float = 0.5

    def __post_init__(self) -> None:
        for f in fields(self):
            check_setting(f.name, getattr(self, f.name))

    @classmethod
    def from_document(cls, doc: Mapping[str, Any], **overrides: Any) -> TrackerSettings:
        """The document's `tracking` object (absent: the defaults), then the caller's overrides (None: unset)."""
        given = doc.get("tracking") or {}
        if not isinstance(given, Mapping):
            raise TrackingError(f"field 'tracking' must be an object, not {type(given).__name__}")
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(given) - names)
        if unknown:
            raise TrackingError(
                f"field 'tracking' has unknown key {unknown[0]!r}; known: {', '.join(sorted(names))}"
            )
        bad = sorted(set(overrides) - names)
        if bad:
            raise TrackingError(f"unknown tracker setting {bad[0]!r}; known: {', '.join(sorted(names))}")
        values = {**given, **{k: v for k, v in overrides.items() if v is not None}}
        return cls(**values)

    def to_json(self) -> dict[str, float]:
        return asdict(self)


def frame_p(pred: Prediction) -> float | None:
    """The probability a frame feeds the tracker: the calibrated p, else 1.0/0.0 from the label; None if unsure."""
    if pred.unsure:
        return None
    if pred.p is not None:
        return float(pred.p)
    return 1.0 if pred.label == 1 else 0.0


def _verdict(p: float) -> int:
    """A frame's own side of one half: +1, −1, or 0 exactly on it."""
    return 1 if p > 0.5 else -1 if p < 0.5 else 0


@dataclass(frozen=True)
class Event:
    """The tracked state of one recognizer changed (previous None: the first state the stream settled on).

    t / frame: the first frame of the evidence (backdated: see the module docstring); confirmed_t /
    confirmed_frame: where the dwell was met and the event was emitted. evidence: the frames from the first one of
    the evidence through the confirmation, as {frame, t, p, smoothed} (at most MAX_EVIDENCE).
    """

    recognizer: str
    state: str
    previous: str | None
    t: float
    frame: int
    confirmed_t: float
    confirmed_frame: int
    evidence: tuple[dict[str, float], ...] = ()

    @property
    def change(self) -> bool:
        return self.previous is not None

    def to_json(self) -> dict[str, Any]:
        return {
            "type": "event",
            "recognizer": self.recognizer,
            "state": self.state,
            "previous": self.previous,
            "change": self.change,
            "t": self.t,
            "frame": self.frame,
            "confirmed_t": self.confirmed_t,
            "confirmed_frame": self.confirmed_frame,
            "evidence": list(self.evidence),
        }


@dataclass
class _Run:
    """Frames in a row on one side: the evidence before a crossing (a streak), or a challenge after it (a run)."""

    side: int  # +1 / -1
    t: float  # the backdated start: the streak's first frame
    frame: int
    evidence: list[dict[str, float]] = field(default_factory=list)
    frames: int = 0  # answered frames since the crossing (the run's own)
    held: float = 0.0  # seconds credited to those frames (each up to the next frame fed)

    def note(self, row: dict[str, float]) -> None:
        if len(self.evidence) < MAX_EVIDENCE:
            self.evidence.append(row)


class _RunCore:
    """The run bookkeeping StateTracker and KStateTracker share (one copy, so the two cannot drift): the clock
    and each run's held time, a run started from the streak behind a crossing, the frames it earns, and the
    confirmation. Subclasses hold `_run`, `_streak`, `_credit_from`, `_last_t`, `frames`, `settings`, `name`,
    and say which state they are in through `_settle` and `state`."""

    _run: _Run | None
    _streak: _Run | None
    _credit_from: float | None
    _last_t: float | None
    frames: int
    settings: TrackerSettings
    name: str
    since: float | None

    @property
    def last_t(self) -> float | None:
        return self._last_t

    def _tick(self, t: float, frame: int | None) -> int:
        """A frame fed at t: refuses time going back, credits the run's last answered frame up to t; its index."""
        if self._last_t is not None and t < self._last_t:
            raise ValueError(f"frame timestamps must not go back in time: {t} after {self._last_t}")
        self._last_t = t
        index = self.frames if frame is None else int(frame)
        self.frames += 1
        if self._credit_from is not None and self._run is not None:  # the run's last frame held until now
            self._run.held += t - self._credit_from
        self._credit_from = None
        return index

    def _challenge(self, side: int, t: float, index: int, row: dict[str, Any], earns: bool) -> Event | None:
        """The smoothed p is on `side`, another state's: go on with the run there (or start one, backdated to the
        streak on that side); `earns`: the frame's own p is past that state's threshold. The Event on confirming."""
        if self._run is not None and self._run.side != side:
            self._run = None
        # the smoothed p has just crossed (or a broken run starts again): the dwell starts here
        if self._run is None:
            streak = self._streak
            if streak is not None and streak.side == side:
                self._run = _Run(side, streak.t, streak.frame, list(streak.evidence))
            else:  # a run that starts again on a frame that only leans this way (a crossing frame never does)
                self._run = _Run(side, t, index, [row])
        else:
            self._run.note(row)
        run = self._run
        if earns:  # a frame that only leans this way (inside the band) earns the run nothing
            run.frames += 1
            self._credit_from = t
        if run.frames < MIN_FRAMES or run.held < self.settings.min_dwell_s - DWELL_SLACK_S:
            return None
        previous = self.state
        self._settle(side)
        self.since, self._run, self._streak = run.t, None, None
        self._credit_from = None
        return Event(self.name, self.state or "", previous, run.t, run.frame, t, index, tuple(run.evidence))

    @property
    def state(self) -> str | None:
        raise NotImplementedError

    def _settle(self, side: int) -> None:
        raise NotImplementedError


class StateTracker(_RunCore):
    """A debounced state for one recognizer, fed (timestamp, Prediction) frame by frame; `update` returns events."""

    def __init__(
        self,
        states: Sequence[str],
        settings: TrackerSettings | None = None,
        name: str = "",
    ) -> None:
        self.positive, self.negative = states[0], states[1]
        self.settings = settings or TrackerSettings()
        self.name = name
        self.side = 0  # +1 positive, −1 negative, 0 not known yet
        self.since: float | None = None  # the backdated start of the current state
        self.smoothed: float | None = None
        self.frames = 0
        self._run: _Run | None = None
        self._streak: _Run | None = None
        self._credit_from: float | None = (
            None  # the time of the run's latest answered frame, if it was the last fed
        )
        self._last_t: float | None = None

    def reset(self) -> None:
        """Forget the state and any pending run (the clock jumped back: a log replayed in a loop, sim time reset)."""
        self.side, self.since, self.smoothed = 0, None, None
        self._run = self._streak = None
        self._credit_from = self._last_t = None

    @classmethod
    def for_recognizer(cls, recognizer: Any, **overrides: Any) -> StateTracker:
        """A tracker with the recognizer document's `tracking` settings and the caller's overrides."""
        settings = TrackerSettings.from_document(recognizer.doc, **overrides)
        if len(recognizer.states) > 2:  # K states: the same rule, one smoothed p per state (KStateTracker)
            return KStateTracker(recognizer.states, settings, name=recognizer.name)  # type: ignore[return-value]
        return cls(recognizer.states, settings, name=recognizer.name)

    @property
    def state(self) -> str | None:
        """The tracked state's name, None until the stream has settled on one."""
        return {1: self.positive, -1: self.negative, 0: None}[self.side]

    @property
    def pending_frame(self) -> int | None:
        """The first frame of the evidence that may still change the state (a caller keeps frames from there on):
        a run's, else a streak's on the other side (it may yet cross)."""
        if self._run is not None:
            return self._run.frame
        if self._streak is not None and self._streak.side != self.side:
            return self._streak.frame
        return None

    def update(self, t: float, pred: Prediction, frame: int | None = None) -> Event | None:
        """Feed one frame (t in seconds of source time, non-decreasing); the Event when the state changes."""
        t = float(t)
        index = self._tick(t, frame)
        p = frame_p(pred)
        if p is None:  # unsure: no evidence either way, the run (if any) neither grows nor breaks
            return None
        a = self.settings.ema_alpha
        self.smoothed = p if self.smoothed is None else a * p + (1 - a) * self.smoothed
        row = {"frame": index, "t": t, "p": p, "smoothed": self.smoothed}
        self._follow_streak(p, t, index, row)
        side = self._side_of(self.smoothed)
        if side == 0 or side == self.side or _verdict(p) == -side:
            self._run = None  # inside the band, back with the state, or a frame saying the other side again
            return None
        return self._challenge(side, t, index, row, self._past(p) == side)

    def _settle(self, side: int) -> None:
        self.side = side

    def _follow_streak(self, p: float, t: float, index: int, row: dict[str, float]) -> None:
        """The answered frames in a row whose own p is past a state's entry threshold: what an event backdates to."""
        past = self._past(p)
        if past == 0:
            self._streak = None
            return
        if self._streak is None or self._streak.side != past:
            self._streak = _Run(past, t, index)
        self._streak.note(row)

    def _past(self, p: float) -> int:
        """+1 / −1 when a frame's own p is past the positive / negative state's entry threshold, else 0."""
        st = self.settings
        return 1 if p >= st.p_high and p > 0.5 else -1 if p <= st.p_low and p < 0.5 else 0

    def _side_of(self, s: float) -> int:
        """Hysteresis: the positive state holds until s ≤ p_low, the negative until s ≥ p_high."""
        st = self.settings
        if self.side == 1:
            return -1 if s <= st.p_low else 1
        if self.side == -1:
            return 1 if s >= st.p_high else -1
        return 1 if s >= st.p_high else -1 if s <= st.p_low else 0


@dataclass(frozen=True)
class Step:
    """One frame through a TrackedSet: each recognizer's prediction and tracked state, and any events."""

    t: float
    frame: int
    predictions: dict[str, Prediction]
    states: dict[str, str | None]
    smoothed: dict[str, float | None]
    events: list[Event]
    #: each recognizer's state names in its order (probs of an uncalibrated binary frame need the other name)
    state_names: dict[str, tuple[str, ...]] = field(default_factory=dict)

    def probs(self, name: str) -> dict[str, float] | None:
        """One p per state (state → p), for `studio watch`'s lines: the recognizer's calibrated `probs` (K states
        or binary); without a calibration 1 for the frame's state and 0 for the others, as the tracker counts it
        (and as `p` reads then); None for an unsure uncalibrated frame."""
        pred = self.predictions[name]
        if pred.probs is not None:
            return {str(k): float(v) for k, v in pred.probs.items()}
        if pred.unsure:
            return None
        names = self.state_names.get(name) or (pred.state,)
        return {s: 1.0 if s == pred.state else 0.0 for s in names}

    def to_json(self) -> dict[str, Any]:
        return {
            "type": "frame",
            "frame": self.frame,
            "t": self.t,
            "recognizers": {
                name: {
                    "p": pred.p if pred.p is not None else frame_p(pred),
                    "calibrated": pred.p is not None,
                    "unsure": pred.unsure,
                    "label": pred.label,
                    "score": pred.score,
                    "smoothed": self.smoothed[name],
                    "state": self.states[name],
                    "probs": self.probs(name),
                    "verdict": pred.verdict,  # "unsure: A or B" names what it is unsure between
                }
                for name, pred in self.predictions.items()
            },
        }


def _state_names(tracker: Any) -> tuple[str, ...]:
    """A tracker's state names in its recognizer's order (a binary one: positive, negative)."""
    states = getattr(tracker, "states", None)
    return tuple(states) if states else (tracker.positive, tracker.negative)


class TrackedSet:
    """A RecognizerSet with one StateTracker per recognizer, fed from one image pass per frame.

    `overrides` apply to every recognizer's settings (e.g. min_dwell_s=1.0); `per_recognizer` maps a name to its
    own overrides on top.
    """

    def __init__(
        self,
        recognizers: RecognizerSet,
        overrides: Mapping[str, Any] | None = None,
        per_recognizer: Mapping[str, Mapping[str, Any]] | None = None,
    ) -> None:
        self.set: RecognizerSet | None = recognizers
        per = dict(per_recognizer or {})
        unknown = sorted(set(per) - set(recognizers.recognizers))
        if unknown:
            raise ValueError(f"no recognizer named {unknown[0]!r} to set tracking for")
        self.trackers = {
            name: StateTracker.for_recognizer(r, **{**(overrides or {}), **per.get(name, {})})
            for name, r in recognizers.recognizers.items()
        }
        self.frames = 0

    @classmethod
    def of_trackers(cls, trackers: Mapping[str, StateTracker]) -> TrackedSet:
        """Trackers without recognizers, for predictions made elsewhere (`feed` only: a replay, a test)."""
        out = cls.__new__(cls)
        out.set, out.trackers, out.frames = None, dict(trackers), 0
        return out

    def update(self, t: float, image: Any, frame: int | None = None) -> Step:
        """Predict one frame with every recognizer (one encoder pass per model) and feed each tracker."""
        if self.set is None:
            raise ValueError("this TrackedSet has no recognizers (of_trackers): feed it predictions instead")
        return self.feed(t, self.set.predict(image), frame)

    def feed(self, t: float, predictions: Mapping[str, Prediction], frame: int | None = None) -> Step:
        """Feed predictions made elsewhere (a batch, a replay) for one frame."""
        index = self.frames if frame is None else int(frame)
        self.frames += 1
        events = []
        for name, tracker in self.trackers.items():
            ev = tracker.update(t, predictions[name], index)
            if ev is not None:
                events.append(ev)
        states = {n: tr.state for n, tr in self.trackers.items()}
        smoothed = {n: tr.smoothed for n, tr in self.trackers.items()}
        names = {n: _state_names(tr) for n, tr in self.trackers.items()}
        return Step(float(t), index, dict(predictions), states, smoothed, events, names)

    def reset(self) -> None:
        """Every tracker forgets its state (see StateTracker.reset)."""
        for tr in self.trackers.values():
            tr.reset()

    def last_t(self) -> float | None:
        ts = [tr.last_t for tr in self.trackers.values() if tr.last_t is not None]
        return max(ts) if ts else None

    def pending_frame(self) -> int | None:
        """The earliest first frame of any run that may still become an event (None: none pending)."""
        pending = [f for f in (tr.pending_frame for tr in self.trackers.values()) if f is not None]
        return min(pending) if pending else None

    def summary(self) -> dict[str, Any]:
        """Every recognizer's state, since when, and its smoothed p (what the ROS node latches on ~summary)."""
        return {
            name: {
                "state": tr.state,
                "since": tr.since,
                "smoothed_p": tr.smoothed,
                "settings": tr.settings.to_json(),
            }
            for name, tr in self.trackers.items()
        }


# --- K states ----------------------------------------------------------------------------------------------
# The tracker for K > 2 states: studio.runtime.tracker's rule with one smoothed probability per state.
#
# The binary StateTracker is this rule's K = 2 case and stays the one binary recognizers use. Generalised:
#
# - Smoothing per state: each state's probability (`Prediction.probs`; without a calibration the frame's state counts
#   1, the others 0) is averaged over the answered frames with the same ema_alpha; unsure frames move nothing.
# - Hysteresis: state k is entered when its smoothed probability reaches θ_k — θ_0 = p_high, every other state
#   1 − p_low — and the current state holds until another is entered. For K = 2 this is the binary rule exactly:
#   entering state 1 at s_1 ≥ 1 − p_low is s_0 ≤ p_low. Both thresholds are at least ½, so at most one state is
#   past its threshold at a time.
# - Dwell: a challenge begins where a state's smoothed probability crosses its θ and goes on while it stays past θ
#   and no answered frame's own top state is another state (one frame saying the old state again ends it, so one
#   glitch frame can start a challenge but never finish one; a tie for the top neither grows nor ends it). It is
#   confirmed after MIN_FRAMES answered frames whose own top state is the challenger and min_dwell_s of held
#   time, credited as in the binary tracker.
# - Backdating: to the first of the answered frames in a row whose own probability of the challenger is past θ.


def frame_probs(pred: Prediction, states: tuple[str, ...]) -> np.ndarray | None:
    """The probabilities a frame feeds the tracker, in the states' order; None if unsure."""
    if pred.unsure:
        return None
    if pred.probs is not None:
        return np.array([float(pred.probs[s]) for s in states])
    out = np.zeros(len(states))
    out[states.index(pred.state)] = 1.0
    return out


class KStateTracker(_RunCore):
    """A debounced state among K states, fed (timestamp, Prediction); the interface of tracker.StateTracker. For
    K = 2 it gives StateTracker's events (tests/test_tracker_k.py); binary recognizers keep StateTracker."""

    def __init__(self, states: Any, settings: TrackerSettings | None = None, name: str = "") -> None:
        self.states = tuple(states)
        self.settings = settings or TrackerSettings()
        self.name = name
        st = self.settings
        self.theta = np.array([st.p_high] + [1.0 - st.p_low] * (len(self.states) - 1))
        self.reset()
        self.frames = 0

    def reset(self) -> None:
        """Forget the state and any pending run (the clock jumped back)."""
        self.current = -1  # the state's index, −1 not known yet
        self.since: float | None = None
        self.smoothed_probs: np.ndarray | None = None
        self._run: _Run | None = None
        self._streak: _Run | None = None
        self._credit_from: float | None = None
        self._last_t: float | None = None

    @property
    def state(self) -> str | None:
        return None if self.current < 0 else self.states[self.current]

    def _settle(self, side: int) -> None:
        self.current = side

    @property
    def smoothed(self) -> float | None:
        """The smoothed probability of the current state (before one is known: of the likeliest)."""
        if self.smoothed_probs is None:
            return None
        k = self.current if self.current >= 0 else int(np.argmax(self.smoothed_probs))
        return float(self.smoothed_probs[k])

    @property
    def pending_frame(self) -> int | None:
        if self._run is not None:
            return self._run.frame
        if self._streak is not None and self._streak.side != self.current:
            return self._streak.frame
        return None

    def update(self, t: float, pred: Prediction, frame: int | None = None) -> Event | None:
        """Feed one frame (t non-decreasing); the Event when the state changes."""
        t = float(t)
        index = self._tick(t, frame)
        p = frame_probs(pred, self.states)
        if p is None:
            return None
        a = self.settings.ema_alpha
        self.smoothed_probs = p if self.smoothed_probs is None else a * p + (1 - a) * self.smoothed_probs
        s = self.smoothed_probs
        own = int(np.argmax(p)) if np.count_nonzero(p == p.max()) == 1 else -1  # the frame's own top state
        self._follow_streak(p, t, index, self._row(index, t, p))
        past = np.flatnonzero(s >= self.theta)
        side = int(past[0]) if past.size == 1 else -1
        if side < 0 or side == self.current or (own >= 0 and own != side):
            self._run = None  # nobody past θ, back with the state, or a frame saying another state again
            return None
        # as StateTracker: only a frame whose own p is past the state's threshold earns the run a frame and time
        earns = bool(p[side] >= self.theta[side] and p[side] > 0.5)
        return self._challenge(side, t, index, self._row(index, t, p), earns)

    def _row(self, index: int, t: float, p: np.ndarray) -> dict[str, Any]:
        k = self.current if self.current >= 0 else int(np.argmax(self.smoothed_probs))
        return {"frame": index, "t": t, "p": float(p[k]), "smoothed": float(self.smoothed_probs[k])}

    def _follow_streak(self, p: np.ndarray, t: float, index: int, row: dict[str, Any]) -> None:
        past = np.flatnonzero((p >= self.theta) & (p > 0.5))
        if past.size != 1:
            self._streak = None
            return
        k = int(past[0])
        if self._streak is None or self._streak.side != k:
            self._streak = _Run(k, t, index)
        self._streak.note(row)
