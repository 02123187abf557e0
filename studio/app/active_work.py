"""The app's active-labelling loop: a quick GA re-tune after each label, and "Label next" from its weights.

No viser: the Label tab runs `retune` in a background thread whenever labels change and shows `history` as a plot
of held-out (D_eval) accuracy against the number of D_opt labels; `label_next` asks studio.tuning.suggest for the most
informative unlabelled image under the latest re-tune's weights. Both take a snapshot of the project (taken under
the app's lock) and the scores come from the cache, so after the first scoring a re-tune costs a fraction of a
second and never blocks a label click.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from studio.project import Project
from studio.tuning import active
from studio.tuning.suggest import suggest


@dataclass
class Point:
    n_labels: int  # labelled images in D_opt when the re-tune ran
    eval_accuracy: float | None  # on the labelled D_eval images; None without any


@dataclass
class ActiveLoop:
    weights: np.ndarray | None = None
    prompts_key: tuple | None = None  # the prompts the weights belong to
    spec: str | None = None
    history: list[Point] = field(default_factory=list)
    note: str = ""
    lock: threading.Lock = field(default_factory=threading.Lock, repr=False)

    def retune(self, project: Project, scorer: Any, cache: Any = None) -> Point | None:
        """Quick GA on the labelled D_opt images; record D_eval accuracy. None (and a note) when it cannot run."""
        from studio.tuning.pipeline import collect

        try:
            data = collect(project, scorer, cache=cache)
        except ValueError as err:
            self.note = str(err)
            return None
        seed = int((project.settings or {}).get("seed", 0))
        w = active.fit_weights(data.opt, seed=seed)
        acc = None if data.eval is None else float(data.eval.accuracy(w))
        point = Point(data.opt.n_images, acc)
        with self.lock:
            self.weights = w
            self.prompts_key = tuple((p.text, p.polarity, p.pair) for p in data.scores.prompts)
            self.spec = scorer.spec
            if self.history and self.history[-1].n_labels == point.n_labels:
                self.history[-1] = point  # a relabel, not a new label: the latest figure stands
            else:
                self.history.append(point)
            self.history.sort(key=lambda p: p.n_labels)
            self.note = ""
        return point

    def weights_for(self, project: Project, scorer: Any) -> np.ndarray | None:
        key = tuple((p.text, p.polarity, p.pair) for p in project.prompts(scorer.kind))
        with self.lock:
            if self.weights is not None and self.prompts_key == key and self.spec == scorer.spec:
                return self.weights
        return None

    def label_next(self, project: Project, scorer: Any, cache: Any = None) -> active.Suggestion | None:
        """The most informative unlabelled image (smallest margin), None when every image has a label."""
        result = suggest(project, scorer, 1, cache=cache, weights=self.weights_for(project, scorer))
        return result.suggestions[0] if result.suggestions else None

    def series(self) -> tuple[np.ndarray, np.ndarray]:
        """(labels, accuracy %) for the plot; NaN where there was no D_eval."""
        with self.lock:
            pts = list(self.history)
        x = np.array([p.n_labels for p in pts], dtype=float)
        y = np.array([np.nan if p.eval_accuracy is None else 100 * p.eval_accuracy for p in pts])
        return x, y
