"""What the node core hands the ROS adapters: the image's header, a message as it arrived, and per processed frame
an `Outputs` (each recognizer's result, the tracked events, the summary, the continuous recognizers' progress) with
`result_statuses` for `~results`. Split from studio.runtime.node (the core that makes them) so the adapters and the
tests can read what a frame publishes without the loading, reloading and threading around it.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

from studio.runtime.node_health import OK, WARN, Status
from studio.runtime.node_progress import ProgressResult
from studio.runtime.predict import Prediction
from studio.runtime.tracker import frame_p


@dataclass(frozen=True)
class Header:
    """The image's std_msgs/Header, as both ROS versions have it (ROS 1's seq is not kept)."""

    sec: int = 0
    nanosec: int = 0
    frame_id: str = ""

    @classmethod
    def of(cls, msg: Any) -> Header:
        h = getattr(msg, "header", None)
        if h is None:
            return cls()
        stamp = h.stamp
        sec = int(getattr(stamp, "sec", getattr(stamp, "secs", 0)))
        nsec = int(getattr(stamp, "nanosec", getattr(stamp, "nsecs", 0)))
        return cls(sec, nsec, str(getattr(h, "frame_id", "")))

    @property
    def seconds(self) -> float | None:
        """The stamp in seconds, None when unset (zero)."""
        return self.sec + self.nanosec * 1e-9 if (self.sec or self.nanosec) else None


@dataclass(frozen=True)
class Incoming:
    """A message as it arrived: its type name (ROS 1 or ROS 2 spelling), and the clocks at arrival."""

    msg: Any
    msgtype: str
    now: float  # the node's clock (ROS time, seconds): the frame's time when the header has no stamp
    received: float = field(default_factory=time.monotonic)


def state_probs(pred: Prediction, states: tuple[str, ...]) -> tuple[tuple[str, float], ...]:
    """One probability per state, in the recognizer's order: a K-state Prediction's own `probs`; for a binary one
    (positive state first) p and 1 − p from the calibrated p, else 1 / 0 from the label, NaN when unsure."""
    probs = getattr(pred, "probs", None)
    if probs:
        return tuple((str(k), float(v)) for k, v in probs.items())
    p = pred.p if pred.p is not None else frame_p(pred)
    if p is None:
        return tuple((st, math.nan) for st in states)
    return ((states[0], float(p)), (states[1], 1.0 - float(p)), *((st, 0.0) for st in states[2:]))


def states_of(tracker: Any) -> tuple[str, ...]:
    """A tracker's state names (a K-state tracker's `states`; a binary one: positive, negative)."""
    states = getattr(tracker, "states", None)
    return tuple(states) if states else (tracker.positive, tracker.negative)


@dataclass(frozen=True)
class RecognizerResult:
    name: str
    topic: str
    prediction: Prediction
    state: str | None  # the tracked state after this frame
    smoothed: float | None
    probs: tuple[tuple[str, float], ...] = ()  # (state, p) per state: ~NAME/probabilities

    @property
    def p(self) -> float | None:
        """What ~NAME/probability carries: the tracker's p (calibrated, else 1/0 from the label), None if unsure."""
        return frame_p(self.prediction)


@dataclass(frozen=True)
class EventOut:
    name: str
    topic: str
    state: str
    positive: bool
    t: float
    frame: int


@dataclass(frozen=True)
class Outputs:
    """What one processed frame publishes."""

    header: Header
    t: float
    frame: int
    results: tuple[RecognizerResult, ...]
    events: tuple[EventOut, ...]
    summary: str | None  # JSON, when a state changed (or a continuous recognizer's event fired)
    progress: tuple[ProgressResult, ...] = ()  # the continuous recognizers (studio.runtime.node_progress)

    def result_statuses(self) -> list[Status]:
        """~results as diagnostic-style statuses (one per recognizer): the message carries the image's header."""
        out = []
        for r in self.results:
            pred = r.prediction
            values = (
                ("p", "nan" if r.p is None else repr(r.p)),
                ("calibrated", str(pred.p is not None).lower()),
                ("unsure", str(pred.unsure).lower()),
                ("verdict", pred.state),
                ("says", pred.verdict),  # "unsure: A or B" names the states it is unsure between
                ("state", r.state or ""),
                ("smoothed", "" if r.smoothed is None else repr(r.smoothed)),
                ("label", str(pred.label)),
                ("score", repr(pred.score)),
                ("frame", str(self.frame)),
                *((f"p[{st}]", repr(p)) for st, p in r.probs),
            )
            out.append(
                Status(WARN if pred.unsure else OK, r.name, r.state or "", self.header.frame_id, values)
            )
        out.extend(r.status(self.frame, self.header.frame_id) for r in self.progress)
        return out


def nan_or(p: float | None) -> float:
    """~NAME/probability's value: NaN for an unsure frame."""
    return math.nan if p is None else float(p)
