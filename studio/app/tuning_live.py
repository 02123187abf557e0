"""What a GA run in the app has shown so far: one record per generation and the best weights, shared by every tab.

The GA reports every generation (a `fast` run, a thousand in a tenth of a second); the record keeps them all, so
the view can draw the whole history whenever it is allowed to update — throttled while the run goes, once more at
the end. D_opt accuracy of the best weights is what the GA is tuned on; D_eval accuracy is kept beside it for
information only: choosing when to stop by it would tune on D_eval.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from studio.tuning.objective import Problem


@dataclass
class LiveRun:
    """A GA run of the app, from the press of Run to its saved TuningRun."""

    project_root: Path
    model_spec: str
    engine: str
    seed: int
    population: int
    generations: int
    prompts: list = field(default_factory=list)  # studio.prompts.Prompt, in weight order
    random_weights: bool = False
    vqa_score: str = "answers"  # VQA: what the GA reads (studio.models.answers.VQA_SCORES); ITR: "answers"
    #: one row per generation: (generation, best E so far, mean E, D_opt accuracy, D_eval accuracy or NaN)
    rows: list[tuple[int, float, float, float, float]] = field(default_factory=list)
    best_weights: np.ndarray | None = None
    run_path: Path | None = None
    #: E on D_opt of the saved weights, in float64 (the fast engine's history is float32 and can differ)
    final_e: float | None = None
    stopped: bool = False
    seconds: float = 0.0
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False, compare=False)
    _acc: tuple[float, float] = field(default=(math.nan, math.nan), init=False, repr=False)
    _acc_of: float = field(default=-math.inf, init=False, repr=False)

    def record(self, generation: int, best: float, mean: float, best_weights: np.ndarray,
               opt: Problem, eval_: Problem | None) -> None:  # fmt: skip
        """Add one generation. Accuracies are recomputed only when the best weights improved (they are the hall
        of fame's: they change only then), so a thousand generations cost a few dozen small products."""
        if self.best_weights is None or best > self._acc_of or generation == 0:
            w = np.asarray(best_weights, dtype=np.float64)
            acc_opt = float(opt.accuracy(w))
            acc_eval = float(eval_.accuracy(w)) if eval_ is not None else math.nan
            self._acc, self._acc_of = (acc_opt, acc_eval), best
        with self.lock:
            self.best_weights = np.array(best_weights, dtype=np.float64)
            self.rows.append((int(generation), float(best), float(mean), *self._acc))

    @property
    def generation(self) -> int:
        with self.lock:
            return self.rows[-1][0] if self.rows else -1

    def last(self) -> tuple[int, float, float, float, float] | None:
        with self.lock:
            return self.rows[-1] if self.rows else None

    def series(self) -> tuple[np.ndarray, ...]:
        """(generation, best E, mean E, D_opt accuracy %, D_eval accuracy %) as arrays for a plot; values that are
        not finite (an all-zero individual's −inf) are carried over from the previous generation."""
        with self.lock:
            rows = list(self.rows)
        if not rows:
            return tuple(np.zeros(0) for _ in range(5))
        arr = np.array(rows, dtype=np.float64)
        for col in (1, 2):
            arr[:, col] = carry_forward(arr[:, col])
        arr[:, 3:] *= 100.0
        return tuple(arr[:, i].copy() for i in range(5))

    def weights(self) -> np.ndarray | None:
        with self.lock:
            return None if self.best_weights is None else self.best_weights.copy()


#: The most points a live chart is sent per series. It is about the chart's width in pixels: more cost bandwidth and
#: redraws (a 100 000-generation run would send 4 MB five times a second to every tab), not detail.
PLOT_POINTS = 2000


def carry_forward(values: np.ndarray) -> np.ndarray:
    """`values` with each non-finite entry replaced by the last finite one before it (those before the first finite
    one by the first; all zeros if none is finite). Vectorised: it runs on every redraw of a growing history."""
    out = np.asarray(values, dtype=np.float64).copy()
    ok = np.isfinite(out)
    if not ok.any():
        return np.zeros_like(out)
    last_ok = np.maximum.accumulate(np.where(ok, np.arange(out.size), -1))
    last_ok[last_ok < 0] = int(np.argmax(ok))
    return out[last_ok]


def thinned(series: tuple[np.ndarray, ...], max_points: int = PLOT_POINTS) -> tuple[np.ndarray, ...]:
    """At most `max_points` rows of aligned `series`, evenly spread and always holding the first and the last (the
    run's end is what a person looks at); fewer rows come back whole."""
    n = len(series[0])
    if n <= max_points:
        return series
    keep = np.unique(np.linspace(0, n - 1, max_points).round().astype(np.int64))
    return tuple(np.asarray(v)[keep] for v in series)
