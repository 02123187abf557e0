"""A loaded continuous recognizer: one image → how far along the change it shows (`progress` in [0, 1]).

The image is scored as a discrete ITR recognizer scores it (N_rand RGB-shifted copies seeded by its content, the
mean over copies of v·d with the folded direction d), and the score mapped through the file's normalisation
(studio.recognizer.continuous.progress_of). `Recognizer.load` hands continuous files to this class, so robot code
loads either form the same way; over a stream, studio.runtime.progress.ProgressTracker smooths and fires events.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from studio.recognizer.continuous import check, progress_of
from studio.recognizer.format import RecognizerError, decode_direction
from studio.recognizer.io import load_document
from studio.runtime.scorers import ready_scorer
from studio.runtime.stages import itr_image_scores


@dataclass(frozen=True)
class ProgressPrediction:
    """progress: 0 at the start state, 1 at the end state (clipped); score: the weighted similarity it came from."""

    progress: float
    score: float
    state: str  # the nearer of the two states' names (progress ≥ 0.5: the end state)
    level: float  # (score − low) / (high − low) unclipped: what ProgressTracker smooths

    def to_json(self) -> dict[str, Any]:
        return {"progress": self.progress, "score": self.score, "state": self.state, "level": self.level}


@dataclass
class ContinuousRecognizer:
    doc: dict[str, Any]
    scorer: Any
    direction: np.ndarray
    name: str = ""

    form = "continuous"
    kind = "itr"

    @classmethod
    def load(cls, path: str | os.PathLike, **kwargs: Any) -> ContinuousRecognizer:
        doc = load_document(path)
        try:
            return cls.from_document(doc, name=Path(path).stem, folder=Path(path).parent, **kwargs)
        except RecognizerError as err:
            raise RecognizerError(f"{path}: {err}") from None

    @classmethod
    def from_document(
        cls,
        doc: Mapping[str, Any],
        *,
        scorer: Any = None,
        device: str | None = None,
        allow_weights_mismatch: bool = False,
        name: str = "",
        backend: str | None = None,
        folder: str | os.PathLike | None = None,
        threads: int | None = None,
    ) -> ContinuousRecognizer:
        doc = json.loads(json.dumps(doc))
        check(doc)
        find = {"device": device, "backend": backend, "folder": folder, "threads": threads}
        scorer = ready_scorer(doc, scorer, allow_weights_mismatch=allow_weights_mismatch, **find)
        out = cls(
            doc, scorer, decode_direction(doc["direction"]), name or doc["model_card"].get("project", "")
        )
        if doc["model_card"].get("random_weights"):
            warnings.warn(
                f"continuous recognizer {out.name or doc['model']['spec']!r} uses {doc['model']['spec']}, a model "
                "with random weights: its progress means nothing; do not use it on a robot",
                UserWarning,
                stacklevel=3,
            )
        return out

    @property
    def states(self) -> tuple[str, str]:
        """(start, end)."""
        return self.doc["states"]["start"], self.doc["states"]["end"]

    @property
    def events(self) -> dict[str, float]:
        return dict(self.doc["events"])

    @property
    def n_rand(self) -> int:
        return int(self.doc["augmentation"]["n_rand"])

    @property
    def max_shift(self) -> float:
        return float(self.doc["augmentation"]["max_shift"])

    @property
    def order(self) -> str:
        return str(self.doc["preprocess"]["order"])

    def scores(self, images: Iterable[Any]) -> np.ndarray:
        """Each image's weighted similarity (the discrete ITR score with this file's direction)."""
        spec = self.doc["model"]["spec"]
        d = self.direction
        return itr_image_scores(self.scorer, images, self.n_rand, self.max_shift, self.order, d, spec)

    def decide(self, score: float) -> ProgressPrediction:
        low, high = self.doc["progress"]["low"], self.doc["progress"]["high"]
        p = float(progress_of(np.array([score]), low, high)[0])
        level = (float(score) - low) / (high - low)
        return ProgressPrediction(p, float(score), self.states[1] if p >= 0.5 else self.states[0], level)

    def predict(self, image: Any) -> ProgressPrediction:
        return self.predict_batch([image])[0]

    def predict_batch(self, images: Iterable[Any]) -> list[ProgressPrediction]:
        return [self.decide(s) for s in self.scores(images)]
