"""The CLI's progress bar for long scoring (tqdm fed by compute_scores' progress(done, total) callback), and the
few output helpers every command shares: text made safe for a terminal, and what a full disk means."""

from __future__ import annotations

import sqlite3
import sys

#: What a cache or file write raises when the disk is full (diskcache sits on sqlite).
WRITE_ERRORS = (OSError, sqlite3.Error)


def printable(text: str) -> str:
    """Text safe to print: undecodable file-name bytes as \\xNN, control characters (an escape sequence in a
    recognizer's note could rewrite the terminal) as their escapes."""
    text = str(text).encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace")
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def write_failed(what: str, err: BaseException) -> str:
    """One line for a failed write: which thing, why, and that a full disk is the usual cause."""
    why = getattr(err, "strerror", None) or str(err) or type(err).__name__
    return f"{what} could not be written ({why}); is the disk full? Free some space and run the command again"


class ScoreBar:
    """Opens lazily, so a run with nothing left to compute (everything cached) prints no bar at all."""

    def __init__(self, desc: str, enabled: bool) -> None:
        self.desc, self.enabled, self.bar = desc, enabled, None

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or (self.bar is None and done >= total):
            return
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(total=total, desc=self.desc, unit="step", file=sys.stderr, dynamic_ncols=True)
        self.bar.total = total
        self.bar.n = done
        self.bar.refresh()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None


def _size(n: float, unit: str) -> str:
    return f"{n / 1e3:.0f}" if unit == "kB" else f"{n / 1e6:.1f}"


def download_text(event) -> str:
    """One line for a download event (studio.models.download.DownloadEvent): file, done / total, rate. In MB, or
    in kB for a file under 1 MB (a config file would read 0.0 MB)."""
    name = printable(event.name)
    unit = "kB" if (event.total or event.done) < 1e6 else "MB"
    done = _size(event.done, unit)
    if event.finished:
        return f"downloaded {name}: {done} {unit} in {event.seconds:.1f} s"
    total = f" / {_size(event.total, unit)}" if event.total else ""
    rate = event.rate
    speed = f"{rate / 1e3:.0f} kB/s" if rate < 1e6 else f"{rate / 1e6:.1f} MB/s"
    return f"downloading {name}: {done}{total} {unit} ({speed})"


class DownloadLine:
    """The CLI's download progress on stderr, for every command that loads a model.

    On a terminal one line is rewritten in place (at most ten times a second). Into a file or a pipe a line is
    written every `every` seconds while a file arrives and one when it is done, so a log stays short: a file that
    takes less than `every` seconds gets its "downloaded" line only.
    """

    def __init__(self, stream=None, every: float = 1.0) -> None:
        self.stream = stream if stream is not None else sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.every = 0.1 if self.tty else every
        self._last: dict[str, float] = {}

    def __call__(self, event) -> None:
        import time

        now = time.monotonic()
        last = self._last.get(event.name)
        if last is None:  # a new file: on a terminal show it at once, in a log after `every`
            self._last[event.name] = now
            if not (self.tty or event.finished):
                return
        elif not (event.finished or now - last >= self.every):
            return
        self._last[event.name] = now
        text = download_text(event)
        if self.tty:
            self.stream.write("\r\x1b[2K" + text + ("\n" if event.finished else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        if event.finished:
            self._last.pop(event.name, None)
