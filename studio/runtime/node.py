"""The core of the ROS nodes: everything `studio ros1` and `studio ros2` share, importing neither rospy nor rclpy.

The adapters (studio.runtime.ros1, studio.runtime.ros2) subscribe, publish and serve; this module decides:

- **frames**: the subscriber's callback hands each message to `offer` (a one-frame mailbox: a frame that waits
  while a newer one arrives is dropped and counted, so a slow model skips frames instead of falling behind the
  robot); one worker thread decodes it (sensor_msgs/Image rgb8 / bgr8 / mono8 or CompressedImage, NumPy and
  OpenCV, no cv_bridge), predicts with every recognizer and feeds the TrackedSet. Frame time is the header's
  stamp, else the node's clock when the frame came; a stamp that goes back (a bag in a loop) restarts tracking.
- **what to publish**: per frame an `Outputs` (studio.runtime.node_outputs, with the result types) — each recognizer's p (NaN when unsure) for `~NAME/probability`,
  the stamped result of every recognizer for `~results`, the events for the latched `~NAME/state` and
  `~NAME/positive`, and `~summary` when a state changed; `summary_json` again once a second as the heartbeat.
- **health**: studio.runtime.node_health's statuses for /diagnostics, with each recognizer's model, weights and
  file sha256, back end and threads.
- **control**: `reload` (the Trigger service, or `check_files` once a second when watch_files is on) loads the
  changed files and swaps them in between two frames; a file that fails is refused, logged, shown as ERROR, and
  its old recognizer keeps running. `reset` forgets every tracked state.
"""

from __future__ import annotations

import json
import os
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

from studio.recognizer.io import file_sha256
from studio.runtime.node_health import NO_FRAME_WARN_S, Health, Status, Throttle
from studio.runtime.node_image import FrameError, decode
from studio.runtime.node_options import NodeSettings
from studio.runtime.node_outputs import (
    EventOut,
    Header,
    Incoming,
    Outputs,
    RecognizerResult,
    state_probs,
    states_of,
)
from studio.runtime.node_progress import ProgressResult, is_progress, progress_tracker, summary_of
from studio.runtime.predict import RandomWeightsWarning, Recognizer, RecognizerSet
from studio.runtime.tracker import StateTracker, TrackedSet, TrackingError, check_setting

#: queue depth of the stamped results and probabilities: a processed frame's result is never dropped at 30 Hz
#: by a listener that is a second late
RESULT_QUEUE = 30
#: what ~NAME/state says when the node cannot answer (every frame of a window failed, or a reset): a late
#: subscriber must not get a state the node no longer stands behind
UNKNOWN = "unknown"
#: the tracking settings that change at run time (option name → TrackerSettings field)
LIVE_TRACKING = {"ema_alpha": "ema_alpha", "p_high": "p_high", "p_low": "p_low", "min_dwell": "min_dwell_s"}


class Log(Protocol):
    def info(self, msg: str) -> None: ...
    def warn(self, msg: str) -> None: ...
    def error(self, msg: str) -> None: ...


def topic_name(name: str) -> str:
    """A recognizer's name as a ROS graph name (letters, digits, underscores; not starting with a digit)."""
    out = "".join(c if c.isalnum() or c == "_" else "_" for c in name) or "recognizer"
    return out if not out[0].isdigit() else f"r_{out}"


@dataclass
class _Loaded:
    path: Path
    sha256: str
    stat: tuple[int, int]
    recognizer: Any  # a Recognizer, or a ContinuousRecognizer (is_progress)
    tracker: Any  # its StateTracker / KStateTracker, or its ProgressTracker


def _stat(path: Path) -> tuple[int, int]:
    st = os.stat(path)
    return st.st_mtime_ns, st.st_size


def _sha256(path: Path) -> str:
    return file_sha256(path)  # a FIFO, a device or an oversized file is refused before a byte is read


class _Mailbox:
    """One slot: put replaces what waits there (returning True: a frame dropped), take waits for the next."""

    def __init__(self) -> None:
        self._cv = threading.Condition()
        self._item: Incoming | None = None
        self._closed = False

    def put(self, item: Incoming) -> bool:
        with self._cv:
            dropped = self._item is not None
            self._item = item
            self._cv.notify()
            return dropped

    def take(self, timeout: float = 0.5) -> Incoming | None:
        with self._cv:
            if self._item is None and not self._closed:
                self._cv.wait(timeout)
            item, self._item = self._item, None
            return item

    def close(self) -> None:
        with self._cv:
            self._closed = True
            self._cv.notify_all()


class NodeCore:
    """The recognizers, their trackers and health behind one node; thread-safe between the callback side
    (offer), the worker (process), and the timers and services (diagnostics, reload, reset)."""

    def __init__(
        self, settings: NodeSettings, node_name: str, log: Log, clock: Callable[[], float] = time.monotonic
    ):
        self.settings = settings
        self.node_name = node_name
        self.log = log
        self.health = Health(clock, window_s=settings.health_window)
        self.throttle = Throttle(clock=clock)
        #: tracking values changed at run time (TrackerSettings field → value): they outlive a reload
        self.live: dict[str, float] = {}
        paths = [Path(p) for p in settings.recognizers]
        names = [p.stem for p in paths]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(
                f"two recognizer files are both named {dup[0]!r}: rename one (the name is the file's stem)"
            )
        self.paths = dict(zip(names, paths, strict=True))
        self.topics = {n: topic_name(n) for n in names}
        self._lock = threading.RLock()  # the tracked set: a frame and a swap take turns
        self._reload_lock = threading.Lock()
        self._loaded = {
            name: self._load(name, path) for name, path in self.paths.items()
        }  # errors stop the start
        self._failed_stat: dict[str, tuple[int, int]] = {}
        #: the continuous recognizers' names (~NAME/progress, ~NAME/event); fixed for the node's life
        self.continuous = frozenset(n for n, ld in self._loaded.items() if is_progress(ld.recognizer))
        self._progress_t: float | None = None  # the last frame time the continuous recognizers saw
        self.tracked = self._assemble(frames=0)
        self._mailbox = _Mailbox()
        self._worker: threading.Thread | None = None
        self._stop = threading.Event()
        #: the image topic as the middleware resolved it (remaps, namespace); the adapter sets it
        self.resolved_topic = settings.image_topic
        #: how the image topic is read (the adapter says: its type and QoS), for /diagnostics
        self.image_transport = ""

    # -- loading ----------------------------------------------------------------------------------------------
    def _load(self, name: str, path: Path) -> _Loaded:
        s = self.settings
        before, sha = _stat(path), _sha256(path)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", RandomWeightsWarning)
            rec = Recognizer.load(
                path,
                device=s.device,
                allow_weights_mismatch=s.allow_weights_mismatch,
                backend=s.backend_arg,
                threads=s.threads_arg,
            )
        if _sha256(path) != sha:
            raise ValueError(f"{path} changed while it was loading; it is read again at its next change")
        for w in caught:
            if issubclass(w.category, RandomWeightsWarning):
                self.log.warn(f"studio: {name}: {w.message}")
        rec.name = name
        overrides = {**s.tracking_overrides(), **self.live}
        if is_progress(rec):
            tracker: Any = progress_tracker(rec, overrides)
        else:
            tracker = StateTracker.for_recognizer(rec, **overrides)
        health = self.health.recognizer(name)
        abstain = getattr(rec, "abstain", None)
        cov = abstain.coverage if abstain is not None else None
        health.expected_unsure = 0.0 if cov is None else max(0.0, 1.0 - float(cov))
        return _Loaded(path, sha, before, rec, tracker)

    def _assemble(self, frames: int) -> TrackedSet:
        """The discrete recognizers' TrackedSet (none: an empty one; the continuous ones are fed in process)."""
        discrete = {n: ld for n, ld in self._loaded.items() if not is_progress(ld.recognizer)}
        tracked = TrackedSet.of_trackers({n: ld.tracker for n, ld in discrete.items()})
        if discrete:
            tracked.set = RecognizerSet({n: ld.recognizer for n, ld in discrete.items()})
        tracked.frames = frames
        return tracked

    def _progressing(self) -> dict[str, _Loaded]:
        return {n: ld for n, ld in self._loaded.items() if n in self.continuous}

    def reload(self, only_changed: bool = False, reason: str = "reload") -> tuple[bool, str]:
        """Load the files again (only_changed: those whose content changed) and swap the good ones in between
        two frames; a bad one is refused and its old recognizer keeps running. (all loaded, what happened)."""
        with self._reload_lock:
            fresh: dict[str, _Loaded] = {}
            errors: dict[str, str] = {}
            for name, path in self.paths.items():
                old = self._loaded[name]
                try:
                    st = _stat(path)
                    if only_changed and st == old.stat:
                        continue
                    if only_changed and self._failed_stat.get(name) == st:
                        continue  # refused already, unchanged since
                    if _sha256(path) == old.sha256:
                        old.stat = st
                        self._failed_stat.pop(name, None)
                        self.health.recognizer(name).error = None
                        continue
                    loaded = self._load(name, path)
                    if is_progress(loaded.recognizer) != (name in self.continuous):
                        was, now = (
                            ("continuous", "discrete")
                            if name in self.continuous
                            else ("discrete", "continuous")
                        )
                        raise ValueError(
                            f"{path} was a {was} recognizer and is now a {now} one: its topics differ, restart the node"
                        )
                    fresh[name] = loaded
                except Exception as err:  # any failure to load: the old recognizer stays
                    errors[name] = (
                        f"{type(err).__name__}: {err}" if not isinstance(err, ValueError) else str(err)
                    )
                    try:
                        self._failed_stat[name] = _stat(path)
                    except OSError:
                        self._failed_stat[name] = (0, 0)
            for name, msg in errors.items():
                self.health.recognizer(
                    name
                ).error = f"reload refused, still running the old recognizer: {msg}"
                self.log.error(f"studio: {reason}: {name} refused ({msg}); the old recognizer keeps running")
            if fresh:
                with self._lock:
                    self._loaded.update(fresh)
                    self.tracked = self._assemble(self.tracked.frames)
                for name in fresh:
                    self._failed_stat.pop(name, None)
                    self.health.recognizer(name).error = None
                    self.health.recognizer(name).unsure.clear()
                    self.log.info(f"studio: {reason}: {name} reloaded from {self.paths[name]}")
            # one clause per recognizer, so no reading of the reply mixes them up
            parts = []
            for name in self.paths:
                if name in errors:
                    parts.append(f"{name}: refused, the old recognizer keeps running ({errors[name]})")
                else:
                    parts.append(f"{name}: {'reloaded' if name in fresh else 'unchanged'}")
            return not errors, "; ".join(parts)

    def check_files(self) -> tuple[bool, str] | None:
        """The timer's file watch: reload the changed files (None when nothing changed)."""
        for name, path in self.paths.items():
            try:
                st = _stat(path)
            except OSError:
                st = (0, 0)
            if st != self._loaded[name].stat and st != self._failed_stat.get(name):
                return self.reload(only_changed=True, reason="file changed")
        return None

    def reset(self) -> str:
        """Every tracker forgets its state (the reset service); the new summary. The adapter publishes UNKNOWN
        on every ~NAME/state, so a late subscriber gets no state from before the reset."""
        with self._lock:
            self.tracked.reset()
            for ld in self._progressing().values():
                ld.tracker.reset()
            self._progress_t = None
        self.log.info("studio: tracking reset")
        return self.summary_json()

    def check_window(self) -> list[str]:
        """The timer's health check: when no frame of a whole window could be answered, every tracked state is
        forgotten; the topics (topic_name) whose latched state the adapter must now publish as UNKNOWN."""
        if not self.health.all_failed():
            return []
        with self._lock:
            held = [n for n, tr in self.tracked.trackers.items() if tr.state is not None]
            held += [n for n, ld in self._progressing().items() if ld.tracker.progress is not None]
            if not held:
                return []
            self.tracked.reset()
            for ld in self._progressing().values():
                ld.tracker.reset()
        self.log.warn(
            f"studio: no frame of the last {self.health.window_s:g} s could be answered: "
            f"{', '.join(held)} now {UNKNOWN}"
        )
        return [self.topics[n] for n in held]

    def set_tracking(self, changes: dict[str, Any]) -> tuple[bool, str]:
        """Change tracking values at run time (option names: ema_alpha, p_high, p_low, min_dwell; None: back to
        the recognizer file's own), checked as the file's `tracking` block is; all or nothing. (ok, reply)."""
        fields_: dict[str, float | None] = {}
        for opt, value in changes.items():
            if opt not in LIVE_TRACKING:
                return False, f"{opt} cannot change at run time (only {', '.join(LIVE_TRACKING)})"
            if value is not None:
                try:
                    check_setting(LIVE_TRACKING[opt], value, label=opt)
                except TrackingError as err:
                    return False, f"refused, nothing changed: {err}"
            fields_[LIVE_TRACKING[opt]] = None if value is None else float(value)
        with self._lock:
            new = {**self.live, **{k: v for k, v in fields_.items() if v is not None}}
            for k, v in fields_.items():
                if v is None:
                    new.pop(k, None)
            fresh: dict[str, Any] = {}
            try:
                for name, ld in self._loaded.items():
                    if name in self.continuous:  # ema_alpha only: the node's, else the file's
                        fresh[name] = progress_tracker(ld.recognizer, new).ema_alpha
                        continue
                    fresh[name] = StateTracker.for_recognizer(
                        ld.recognizer, **{**self.settings.tracking_overrides(), **new}
                    ).settings
            except TrackingError as err:
                return False, f"refused, nothing changed: {err}"
            self.live = new
            for name, settings in fresh.items():
                if name in self.continuous:
                    self._loaded[name].tracker.ema_alpha = settings
                    continue
                self._loaded[name].tracker.settings = settings
        said = ", ".join(f"{k}={'the file' + chr(39) + 's' if v is None else v}" for k, v in changes.items())
        self.log.info(f"studio: tracking changed: {said}")
        return True, f"tracking changed: {said}"

    def no_publisher_warning(self, publishers: int, expected: str, since: float) -> str | None:
        """The timer's check that the camera is there: a line naming the topic and the type expected when the
        image topic has had no publisher for NO_FRAME_WARN_S (None: there is one, or not that long yet)."""
        if publishers > 0 or self.health.clock() - since < NO_FRAME_WARN_S:
            return None
        return (
            f"studio: no publisher on {self.resolved_topic} for {self.health.clock() - since:.0f} s "
            f"(subscribed as {expected}): remap image to the camera's topic, or set image_type if it "
            "publishes the other type"
        )

    # -- frames -----------------------------------------------------------------------------------------------
    def offer(self, item: Incoming) -> None:
        """The subscriber's callback: leave the frame for the worker (a frame still waiting is dropped)."""
        self.health.received(Header.of(item.msg).seconds)
        if self._mailbox.put(item):
            self.health.drop()

    def start(self, publish: Callable[[Outputs], None]) -> None:
        """The worker thread: take, process and publish frames until stop()."""

        def work() -> None:
            while not self._stop.is_set():
                item = self._mailbox.take()
                if item is None:
                    continue
                out = self.process(item)
                if out is not None:
                    try:
                        publish(out)
                    except Exception as err:  # the middleware shutting down under us
                        if not self._stop.is_set():
                            self.log.error(f"studio: publishing failed: {err}")

        self._worker = threading.Thread(target=work, name="studio-frames", daemon=True)
        self._worker.start()

    def stop(self) -> None:
        self._stop.set()
        self._mailbox.close()
        if self._worker is not None:
            self._worker.join(timeout=10)

    def process(self, item: Incoming) -> Outputs | None:
        """Decode, predict and track one frame; None when it was skipped (said in the log, counted in health)."""
        try:
            rgb = decode(item.msg, item.msgtype)
        except Exception as err:
            kind = err.kind if isinstance(err, FrameError) else type(err).__name__
            self.health.fail(str(err), kind=kind)
            self._log_failure(kind, f"frame on {self.resolved_topic} skipped: {err}")
            return None
        header = Header.of(item.msg)
        t = header.seconds if header.seconds is not None else item.now
        with self._lock:
            tracked = self.tracked
            progressing = self._progressing()
            lasts = [x for x in (tracked.last_t(), self._progress_t) if x is not None]
            last = max(lasts) if lasts else None
            if last is not None and t < last:
                self.log.warn(f"studio: time went back from {last:.3f} to {t:.3f} s: tracking starts afresh")
                tracked.reset()
                for ld in progressing.values():
                    ld.tracker.reset()
            try:
                if tracked.trackers:
                    step = tracked.update(t, rgb)
                else:  # continuous recognizers only
                    step = tracked.feed(t, {})
                progress = []
                for n, ld in progressing.items():
                    pred = ld.recognizer.predict(rgb)
                    progress.append(
                        ProgressResult(n, self.topics[n], pred, ld.tracker.update(t, pred.level, step.frame))
                    )
                self._progress_t = t if progressing else None
            except Exception as err:
                what = f"{type(err).__name__}: {err}"
                self.health.fail(what, kind=f"prediction {type(err).__name__}", prediction=True)
                self._log_failure(f"prediction {type(err).__name__}", f"prediction failed: {what}")
                return None
            results = tuple(
                RecognizerResult(
                    n,
                    self.topics[n],
                    pred,
                    step.states[n],
                    step.smoothed[n],
                    state_probs(pred, states_of(tracked.trackers[n])),
                )
                for n, pred in step.predictions.items()
            )
            events = []
            for ev in step.events:
                tracker = tracked.trackers[ev.recognizer]
                events.append(
                    EventOut(
                        ev.recognizer,
                        self.topics[ev.recognizer],
                        ev.state,
                        ev.state == states_of(tracker)[0],  # K states: the first (binary: the positive)
                        ev.t,
                        ev.frame,
                    )
                )
                self.log.info(f"studio: {ev.recognizer} → {ev.state} at t={ev.t:.3f} (frame {ev.frame})")
            for r in progress:
                for pev in r.events:
                    self.log.info(f"studio: {r.name} {pev.name} at t={pev.t:.3f} (frame {pev.frame})")
            fired = events or any(r.events for r in progress)
            summary = self.summary_json() if fired else None
        answered = {r.name: r.prediction.unsure for r in results} | {r.name: False for r in progress}
        self.health.done(item.received, answered)
        return Outputs(header, t, step.frame, results, tuple(events), summary, tuple(progress))

    def _log_failure(self, kind: str, line: str) -> None:
        """One ERROR line per kind of failure per THROTTLE_S, with how many frames it stands for."""
        count = self.throttle.note(kind)
        if count is not None:
            more = f" ({count} frames of this kind since the last line)" if count > 1 else ""
            self.log.error(f"studio: {line}{more}")

    def state_names(self, name: str) -> tuple[str, ...]:
        with self._lock:
            return states_of(self.tracked.trackers[name])

    # -- what it reports --------------------------------------------------------------------------------------
    def summary_json(self) -> str:
        """~summary: every recognizer's state, since when (backdated, frame time) and smoothed p."""
        with self._lock:
            doc = {
                "image_topic": self.resolved_topic,
                "frames": self.tracked.frames,
                "recognizers": {
                    **self.tracked.summary(),
                    **{n: summary_of(ld.tracker) for n, ld in self._progressing().items()},
                },
            }
        return json.dumps(doc)

    def backend_of(self, name: str) -> str:
        """onnx (the exported tower in onnxruntime) or torch, with the model library that torch runs."""
        info = self._loaded[name].recognizer.scorer.backend_info or {}
        lib = info.get("backend")
        return "onnx" if lib == "onnx" else f"torch ({lib})" if lib else "torch"

    def diagnostics(self) -> list[Status]:
        """The statuses for /diagnostics: the node's frames, then one per recognizer."""
        s = self.settings
        threads = str(s.threads) if s.threads else "library default"
        out = [
            self.health.node_status(
                self.node_name,
                (
                    ("image topic", self.resolved_topic),
                    ("image subscription", self.image_transport),
                    ("threads", threads),
                    ("backend asked", s.backend),
                ),
                waiting_for=f"{self.resolved_topic} ({self.image_transport.split(',')[0]})",
            )
        ]
        with self._lock:
            states = {n: tr.state for n, tr in self.tracked.trackers.items()}
            states |= {
                n: ld.tracker.history[-1].name if ld.tracker.history else None
                for n, ld in self._progressing().items()
            }
            loaded = dict(self._loaded)
        for name, ld in loaded.items():
            doc = ld.recognizer.doc
            values = (
                ("model", str(doc["model"]["spec"])),
                ("weights sha256", str(doc["model"]["weights_sha256"])),
                ("backend", self.backend_of(name)),
                ("threads", threads),
                ("file", str(ld.path)),
                ("file sha256", ld.sha256),
                ("onnx sha256", str((doc.get("onnx") or {}).get("sha256", ""))),
                ("random weights", str(bool(doc["model_card"].get("random_weights"))).lower()),
            )
            out.append(self.health.recognizer_status(self.node_name, name, states[name], values))
        return out
