"""The ROS nodes' health: frame counters, latency, unsure rates, and the diagnostic statuses made of them.

Plain data, no ROS: the adapters turn each `Status` into a diagnostic_msgs/DiagnosticStatus (ROS 1's level is an
int8, ROS 2's a byte) and publish the list on /diagnostics once a second, as diagnostic_updater would.

Levels follow diagnostic_msgs: OK, WARN (no frame for NO_FRAME_WARN_S; a recognizer unsure on more frames than
its abstention band let through on tuning's out-of-fold images, plus UNSURE_SLACK), ERROR (a recognizer file
that failed to (re)load, or a prediction that raised: the node is running on the old recognizer or not at all).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import dataclass, field

OK, WARN, ERROR, STALE = 0, 1, 2, 3
#: seconds without a frame before the node's status turns WARN
NO_FRAME_WARN_S = 5.0
#: frames over which latency and unsure rates are taken
WINDOW = 100
#: frames needed in the window before an unsure rate can warn (a few unsure frames at start-up are noise)
UNSURE_MIN_FRAMES = 20
#: how far above the band's own share (1 − coverage on tuning's out-of-fold images) the live rate may go
UNSURE_SLACK = 0.10


@dataclass(frozen=True)
class Status:
    """One diagnostic_msgs/DiagnosticStatus: level, name, message, hardware_id and key/value pairs (strings)."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: tuple[tuple[str, str], ...] = ()

    def value(self, key: str) -> str:
        return dict(self.values)[key]


def percentile(values: Iterable[float], q: float) -> float | None:
    """The q-th percentile (0–100) by linear interpolation, None for no values (numpy's default method)."""
    xs = sorted(values)
    if not xs:
        return None
    pos = (len(xs) - 1) * q / 100.0
    lo = int(pos)
    hi = min(lo + 1, len(xs) - 1)
    return xs[lo] + (xs[hi] - xs[lo]) * (pos - lo)


@dataclass
class RecognizerHealth:
    """Per recognizer: the recent unsure flags, the expected unsure share, and the last load error."""

    expected_unsure: float = 0.0
    unsure: deque[bool] = field(default_factory=lambda: deque(maxlen=WINDOW))
    error: str | None = None

    def unsure_rate(self) -> float | None:
        return sum(self.unsure) / len(self.unsure) if self.unsure else None

    def too_unsure(self) -> bool:
        rate = self.unsure_rate()
        return (
            rate is not None
            and len(self.unsure) >= UNSURE_MIN_FRAMES
            and rate > self.expected_unsure + UNSURE_SLACK
        )


class Health:
    """Counters the node's threads update (under one lock) and the statuses read from them."""

    def __init__(self, clock=time.monotonic) -> None:
        self.clock = clock
        self.lock = threading.Lock()
        self.started = clock()
        self.frames_in = 0
        self.processed = 0
        self.dropped = 0
        self.failed = 0
        self.last_frame: float | None = None
        self.last_error: str | None = None
        self.predict_error: str | None = None
        self.latency_ms: deque[float] = deque(maxlen=WINDOW)
        self.recognizers: dict[str, RecognizerHealth] = {}

    def received(self) -> None:
        with self.lock:
            self.frames_in += 1
            self.last_frame = self.clock()

    def drop(self) -> None:
        with self.lock:
            self.dropped += 1

    def fail(self, err: str, *, prediction: bool = False) -> None:
        with self.lock:
            self.failed += 1
            self.last_error = err
            if prediction:
                self.predict_error = err

    def done(self, received: float, unsure: dict[str, bool]) -> None:
        """One frame processed: latency from its arrival, each recognizer's unsure flag."""
        with self.lock:
            self.processed += 1
            self.predict_error = None
            self.latency_ms.append((self.clock() - received) * 1000.0)
            for name, flag in unsure.items():
                self.recognizers.setdefault(name, RecognizerHealth()).unsure.append(flag)

    def recognizer(self, name: str) -> RecognizerHealth:
        with self.lock:
            return self.recognizers.setdefault(name, RecognizerHealth())

    def node_status(self, node: str, extra: Iterable[tuple[str, str]] = ()) -> Status:
        with self.lock:
            now = self.clock()
            age = now - (self.last_frame if self.last_frame is not None else self.started)
            med = percentile(self.latency_ms, 50)
            p95 = percentile(self.latency_ms, 95)
            values = (
                ("frames in", str(self.frames_in)),
                ("frames processed", str(self.processed)),
                ("frames dropped", str(self.dropped)),
                ("frames failed", str(self.failed)),
                ("latency median ms", "" if med is None else f"{med:.2f}"),
                ("latency p95 ms", "" if p95 is None else f"{p95:.2f}"),
                ("seconds since last frame", f"{age:.1f}"),
                *extra,
            )
            if age >= NO_FRAME_WARN_S:
                what = "no frame yet" if self.last_frame is None else "no frame"
                return Status(WARN, f"{node}: frames", f"{what} for {age:.0f} s", node, values)
            if self.last_error and self.failed and self.processed == 0:
                return Status(WARN, f"{node}: frames", f"frames fail: {self.last_error}", node, values)
            return Status(OK, f"{node}: frames", "receiving", node, values)

    def recognizer_status(
        self, node: str, name: str, state: str | None, values: Iterable[tuple[str, str]]
    ) -> Status:
        with self.lock:
            h = self.recognizers.setdefault(name, RecognizerHealth())
            rate = h.unsure_rate()
            vals = (
                ("state", state or ""),
                ("unsure rate", "" if rate is None else f"{rate:.3f}"),
                ("unsure share expected", f"{h.expected_unsure:.3f}"),
                *values,
            )
            title = f"{node}: {name}"
            if h.error:
                return Status(ERROR, title, h.error, node, vals)
            if self.predict_error:
                return Status(ERROR, title, f"prediction failed: {self.predict_error}", node, vals)
            if h.too_unsure():
                return Status(
                    WARN,
                    title,
                    f"unsure on {rate:.0%} of the last {len(h.unsure)} frames (tuning: {h.expected_unsure:.0%})",
                    node,
                    vals,
                )
            return Status(OK, title, state or "no state yet", node, vals)
