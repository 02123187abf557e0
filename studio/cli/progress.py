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
