"""The CLI's progress bar for long scoring: tqdm fed by compute_scores' progress(done, total) callback."""

from __future__ import annotations

import sys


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
