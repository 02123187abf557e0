"""Background work of the app (scoring, tuning, evaluating, exporting): a thread with progress, an estimate of the
time left, and a stop flag — plain Python, no viser, so it is tested directly.

Model work takes seconds to minutes, and viser runs callbacks in a small thread pool: done in a callback it would
hold a pool thread (and, under the app's lock, every edit) for that long. A job runs in its own thread instead, and
reports through `on_change`, which is throttled so a chatty worker (a GA generation every millisecond) costs the
browser at most a few updates a second; the last report always goes out.

Jobs live in named slots: one job per slot at a time, so a second press of "Tune" while a run is going is refused
with a clear message instead of starting a second run that races the first.
"""

from __future__ import annotations

import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

#: Most updates a second that a job pushes to the browser while it runs.
UPDATES_PER_SECOND = 5.0

STATES = ("idle", "running", "done", "stopped", "failed")


class JobBusy(ValueError):
    """A job of this slot is already running."""


class JobStopped(Exception):
    """Raised inside the worker (from `progress` or `check_stop`) when the user asked the job to stop."""


class Throttle:
    """`due()` is True at most once per `interval` seconds (and always the first time)."""

    def __init__(
        self, interval: float = 1.0 / UPDATES_PER_SECOND, clock: Callable[[], float] = time.monotonic
    ):
        self.interval = interval
        self.clock = clock
        self._last: float | None = None

    def due(self) -> bool:
        now = self.clock()
        if self._last is None or now - self._last >= self.interval:
            self._last = now
            return True
        return False


@dataclass(frozen=True)
class JobStatus:
    """A consistent snapshot of a job, for showing it."""

    slot: str
    title: str
    state: str = "idle"  # one of STATES
    phase: str = ""  # what it is doing now, in words ("loading the model", "scoring", …)
    done: int = 0
    total: int = 0
    started: float = 0.0  # time.monotonic()
    #: when the current phase reported progress first (work before it — loading a model — is not in the rate)
    counting_since: float | None = None
    finished: float | None = None
    error: str | None = None
    stop_requested: bool = False
    #: the current phase's own unit, over the view's: "bytes" (a download) reads as "x / y MB"
    unit: str = ""

    @property
    def running(self) -> bool:
        return self.state == "running"

    @property
    def fraction(self) -> float:
        """Share of the current phase done, in [0, 1]; 1 when there was nothing to do."""
        if self.state in ("done",):
            return 1.0
        if self.total <= 0:
            return 0.0 if self.running else 1.0
        return min(1.0, max(0.0, self.done / self.total))

    def elapsed(self, now: float | None = None) -> float:
        end = self.finished if self.finished is not None else (time.monotonic() if now is None else now)
        return max(0.0, end - self.started)

    def eta(self, now: float | None = None) -> float | None:
        """Seconds left in the current phase at the rate seen so far; None until there is a rate to go by."""
        if not self.running or self.counting_since is None or self.done <= 0 or self.total <= 0:
            return None
        now = time.monotonic() if now is None else now
        spent = now - self.counting_since
        if spent <= 0:
            return None
        return max(0.0, (self.total - self.done) * spent / self.done)


def format_seconds(s: float) -> str:
    if s < 10:
        return f"{s:.1f} s"
    if s < 90:
        return f"{s:.0f} s"
    return f"{int(s // 60)} min {int(s % 60):02d} s"


def describe(status: JobStatus, unit: str = "steps", now: float | None = None) -> str:
    """One line for people: what the job is doing, how far, how long is left (or how long it took)."""
    if status.state == "idle":
        return ""
    if status.state == "failed":
        return f"{status.title}: failed — {status.error}"
    took = format_seconds(status.elapsed(now))
    if status.state == "stopped":
        return f"{status.title}: stopped after {took}"
    if status.state == "done":
        return f"{status.title}: done in {took}"
    line = f"{status.title}: {status.phase or 'working'}"
    if status.stop_requested:
        line += " (stopping…)"
    if status.total > 0 and (status.unit or unit) == "bytes":
        line += f": {status.done / 1e6:.1f} / {status.total / 1e6:.1f} MB"
        left = status.eta(now)
        line += f", about {format_seconds(left)} left" if left is not None else ""
    elif status.total > 0:
        line += f" — {status.done} / {status.total} {status.unit or unit}"
        left = status.eta(now)
        line += f", about {format_seconds(left)} left" if left is not None else ", estimating the time left…"
    return line


class Job:
    """One piece of background work. `work(job)` runs in a new thread; it calls `job.progress(done, total)` (which
    raises JobStopped once a stop was asked for) and `job.phase(...)`, and returns the result."""

    def __init__(
        self,
        slot: str,
        title: str,
        work: Callable[[Job], Any],
        on_change: Callable[[Job], None] | None = None,
        *,
        throttle: Throttle | None = None,
    ) -> None:
        self.work = work
        self.on_change = on_change
        self.throttle = throttle or Throttle()
        self.stop_event = threading.Event()
        self.result: Any = None
        self._lock = threading.Lock()
        self._status = JobStatus(slot, title)
        self._thread: threading.Thread | None = None
        self._finished = threading.Event()

    # -- the worker's side --------------------------------------------------------------------------------------
    def phase(self, text: str, total: int = 0, unit: str = "") -> None:
        """A new stage of the work (its own progress count, in `unit` when not the view's); always reported."""
        with self._lock:
            self._status = replace(
                self._status, phase=text, done=0, total=total, counting_since=None, unit=unit
            )
        self._report(force=True)

    def progress(self, done: int, total: int) -> None:
        """Progress of the current phase (the signature of studio.scoring.scores' progress callback); raises JobStopped
        once a stop was asked for, which ends work that has no stop of its own (scoring keeps what it cached)."""
        self.check_stop()
        self.advance(done, total)

    def advance(self, done: int, total: int) -> None:
        """Progress, without the stop check: for work that stops by itself (the GA, given `stop_event`)."""
        with self._lock:
            since = self._status.counting_since
            if since is None or done < self._status.done:
                since = time.monotonic()
            self._status = replace(self._status, done=int(done), total=int(total), counting_since=since)
        self._report(force=done >= total)

    def check_stop(self) -> None:
        if self.stop_event.is_set():
            raise JobStopped

    def report(self) -> None:
        """Tell the view, if the throttle allows (the worker's own data changed, e.g. a GA generation)."""
        self._report(force=False)

    # -- the app's side -----------------------------------------------------------------------------------------
    @property
    def status(self) -> JobStatus:
        with self._lock:
            return self._status

    def start(self) -> Job:
        with self._lock:
            self._status = replace(self._status, state="running", started=time.monotonic(), phase="starting")
        self._thread = threading.Thread(target=self._run, name=f"studio-{self._status.slot}", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Ask the work to stop at its next check; what it has done so far is kept (the worker decides how)."""
        self.stop_event.set()
        with self._lock:
            self._status = replace(self._status, stop_requested=True)
        self._report(force=True)

    def wait(self, timeout: float | None = None) -> bool:
        """Block until the job has finished and its last report is out; False on timeout."""
        return self._finished.wait(timeout)

    def _run(self) -> None:
        state, error = "done", None
        try:
            self.result = self.work(self)
            if self.stop_event.is_set():
                state = "stopped"
        except JobStopped:
            state = "stopped"
        except Exception as err:  # shown in the app; a traceback on the server's console for a bug
            state, error = "failed", _message(err)
            if not _is_user_error(err):
                traceback.print_exc()
        with self._lock:
            self._status = replace(self._status, state=state, error=error, finished=time.monotonic())
        try:
            self._report(force=True)
        finally:
            self._finished.set()

    def _report(self, *, force: bool) -> None:
        if self.on_change is None:
            return
        if self.throttle.due() or force:
            try:
                self.on_change(self)
            except Exception:  # a broken view must not kill the work
                traceback.print_exc()


def _is_user_error(err: BaseException) -> bool:
    return isinstance(err, (ValueError, OSError))


def _message(err: BaseException) -> str:
    text = str(err) or type(err).__name__
    return text if _is_user_error(err) else f"{type(err).__name__}: {text}"


class Jobs:
    """The app's running jobs by slot; at most one per slot."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._jobs: dict[str, Job] = {}

    def get(self, slot: str) -> Job | None:
        with self._lock:
            return self._jobs.get(slot)

    def running(self, slot: str) -> bool:
        job = self.get(slot)
        return job is not None and job.status.running

    def start(
        self,
        slot: str,
        title: str,
        work: Callable[[Job], Any],
        on_change: Callable[[Job], None] | None = None,
        *,
        throttle: Throttle | None = None,
        exclusive_with: tuple[str, ...] = (),
    ) -> Job:
        """Start a job in `slot`; JobBusy when one is running there (or in a slot named in `exclusive_with`)."""
        with self._lock:
            for s in (slot, *exclusive_with):
                other = self._jobs.get(s)
                if other is not None and other.status.running:
                    raise JobBusy(f"{other.status.title} is still running; wait for it or stop it first")
            job = Job(slot, title, work, on_change, throttle=throttle)
            self._jobs[slot] = job
        return job.start()

    def stop(self, slot: str) -> bool:
        job = self.get(slot)
        if job is None or not job.status.running:
            return False
        job.stop()
        return True
