"""Loaded recognizers and their predictions: load recognizer JSON files and predict states from camera images.

Only numpy, the model libraries (through studio.models) and OpenCV for decoding are needed — never viser, deap or
diskcache, so a robot installs the base package without the studio's extras. Every prediction repeats tuning's
augmentation: N_rand RGB-shifted copies seeded by the image's content hash, so a picture from the training set
scores exactly as it did in the score matrices.

ITR recognizers of the same model share one image-encoder pass (RecognizerSet); each then costs one dot product
per copy with its folded direction. VQA recognizers of the same model share the vision encoder too, and the
union of their questions is asked once.

The model each recognizer runs on is found and checked in studio.runtime.scorers, and the stages of a prediction
(copies, embeddings, answers, shares) are in studio.runtime.stages; their names stay importable from here.
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from studio import decision as dec
from studio import states as st
from studio.recognizer.continuous import is_continuous
from studio.recognizer.format import RecognizerError, decode_directions
from studio.recognizer.io import load_document
from studio.recognizer.migrate import migrate
from studio.recognizer.validate import validate
from studio.runtime.scorers import BACKENDS, apply_threads, ready_scorer, scorer_for, shared_scorer
from studio.runtime.stages import (
    answer_rows,
    as_rgb,
    check_dim,
    copies_for,
    embed_copies,
    image_embeddings,
    itr_image_scores,
    parsed_answers,
    shares_from,
    vqa_answer_rows,
    vqa_answers,
    vqa_shares,
)

__all__ = [
    "BACKENDS",
    "Prediction",
    "RandomWeightsWarning",
    "Recognizer",
    "RecognizerError",
    "RecognizerSet",
    "answer_rows",
    "apply_threads",
    "as_rgb",
    "copies_for",
    "embed_copies",
    "image_embeddings",
    "parsed_answers",
    "scorer_for",
    "shared_scorer",
    "vqa_answer_rows",
    "vqa_answers",
    "vqa_shares",
]


class RandomWeightsWarning(UserWarning):
    """A recognizer made with a random-weight model (tiny:*, openclip-random:*) was loaded."""


@dataclass(frozen=True)
class Prediction:
    """label is +1 (the positive state), −1, or 0 when unsure; margin = score − threshold, its sign the leaning.

    p is the calibrated probability of the positive state (None when the recognizer carries no calibration);
    unsure is True on a tie or when p falls inside the recognizer's abstention band, and then state is "unsure"
    and label 0, so code that acts on label == 1 never acts on a coin toss (studio.decision.verdicts).

    probs maps every state name to its probability (binary: {positive: p, negative: 1 − p}; None without a
    calibration); `between` names the two likeliest states, the top one first (what an unsure verdict is between).
    K > 2 states: label is 1 + the state's index (1 … K, the first state 1 as in the binary case), 0 when unsure;
    score is the top state's score and margin its lead over the second's; p is the top state's probability.
    """

    state: str
    label: int
    score: float
    margin: float
    p: float | None = None
    unsure: bool = False
    probs: Mapping[str, float] | None = None
    between: tuple[str, str] | None = None

    @property
    def verdict(self) -> str:
        """The state, or ``unsure: A or B`` naming what it is unsure between."""
        if self.unsure and self.between is not None:
            return st.unsure_text(*self.between)
        return self.state


@dataclass
class Recognizer:
    """One loaded recognizer: its document, the scorer that runs it, and what the decision needs."""

    doc: dict[str, Any]
    scorer: Any
    direction: np.ndarray | None = None  # ITR: (d,) float32 (binary) or (d, K) (K > 2 states, one per state)
    questions: list[str] = field(default_factory=list)  # VQA
    polarities: np.ndarray | None = None  # VQA
    weights: np.ndarray | None = None  # VQA
    name: str = ""
    calibration: Any = None  # dec.Calibration (binary) or st.KCalibration (K > 2)
    abstain: dec.Abstain | None = None
    vqa_score: str = "answers"  # VQA: decision.vqa_score, "answers" (yes share) or "p_yes" (mean P(state +1))
    prompt_states: np.ndarray | None = None  # VQA: each question's state index

    # -- loading --------------------------------------------------------------------------------------------
    @classmethod
    def load(
        cls,
        path: str | os.PathLike,
        *,
        scorer: Any = None,
        device: str | None = None,
        allow_weights_mismatch: bool = False,
        backend: str | None = None,
        threads: int | None = None,
        trust_onnx: bool = False,
    ) -> Recognizer:
        """Read, migrate and validate a recognizer file, then load (or reuse) its model and check its weights.

        RecognizerError when the file is unusable or the weights' sha256 differs from the recorded one (unless
        allow_weights_mismatch: then the prompts' tuned weights are applied to a model they were not tuned on).
        backend: "torch" (the model library), "onnx" (the file's exported image tower, run by onnxruntime), or
        None: torch where it is installed, else the ONNX tower when the file has one.
        threads: the model's intra-op threads (None: the libraries' defaults; studio.runtime.scorers.apply_threads).
        trust_onnx: run an ONNX tower using operators outside the exported towers' allowlist (loops, data-sized
        outputs: studio.models.onnx_ops), for a tower from a source you trust.
        """
        doc = load_document(path)
        try:
            if is_continuous(doc):  # a progress recognizer (studio.runtime.continuous), loaded the same way
                from studio.runtime.continuous import ContinuousRecognizer

                return ContinuousRecognizer.from_document(  # type: ignore[return-value]
                    doc,
                    scorer=scorer,
                    device=device,
                    allow_weights_mismatch=allow_weights_mismatch,
                    name=Path(path).stem,
                    backend=backend,
                    folder=Path(path).parent,
                    threads=threads,
                )
            return cls.from_document(
                doc,
                scorer=scorer,
                device=device,
                allow_weights_mismatch=allow_weights_mismatch,
                name=Path(path).stem,
                backend=backend,
                folder=Path(path).parent,
                threads=threads,
                trust_onnx=trust_onnx,
            )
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
        trust_onnx: bool = False,
    ) -> Recognizer:
        """folder: where the file lay (its ONNX tower is beside it)."""
        doc = migrate(json.loads(json.dumps(doc)))  # a private copy, in the current layout
        validate(doc)
        find = {"device": device, "backend": backend, "folder": folder, "threads": threads}
        trust = {"allow_weights_mismatch": allow_weights_mismatch, "trust_onnx": trust_onnx}
        scorer = ready_scorer(doc, scorer, **trust, **find)
        out = cls(doc=doc, scorer=scorer, name=name or doc["model_card"].get("project", ""))
        k = len(doc["states"])
        if doc.get("calibration") is not None:
            calibration = st.KCalibration if k > 2 else dec.Calibration
            out.calibration = calibration.from_json(doc["calibration"])
        if doc.get("abstain") is not None:
            out.abstain = dec.Abstain.from_json(doc["abstain"])
        if doc["kind"] == "itr":
            folded = decode_directions(doc)
            out.direction = folded[:, 0] if k == 2 else folded
        else:
            out.questions = [p["text"] for p in doc["prompts"]]
            # K > 2: each question asks "is it state k?", so its share is the share of "yes" (polarity +1)
            out.polarities = np.array(
                [p["polarity"] if k == 2 else 1 for p in doc["prompts"]], dtype=np.int64
            )
            out.prompt_states = np.array([p["state"] for p in doc["prompts"]], dtype=np.int64)
            out.weights = np.array([p["weight"] for p in doc["prompts"]], dtype=np.float64)
            out.vqa_score = doc["decision"].get("vqa_score", "answers")
        if doc["model_card"].get("random_weights"):
            spec = doc["model"]["spec"]
            # The CLI prints this too; a program calling the runtime must hear it as well (a robot acting on noise).
            warnings.warn(
                f"recognizer {out.name or spec!r} uses {spec}, a model with random weights: its predictions mean "
                "nothing; do not use it on a robot",
                RandomWeightsWarning,
                stacklevel=3,
            )
        return out

    # -- what it records ------------------------------------------------------------------------------------
    @property
    def kind(self) -> str:
        return self.doc["kind"]

    @property
    def states(self) -> tuple[str, ...]:
        """The state names in order (binary: positive, negative)."""
        return tuple(self.doc["states"])

    @property
    def n_states(self) -> int:
        return len(self.doc["states"])

    @property
    def threshold(self) -> float:
        return float(self.doc["decision"]["threshold"])

    @property
    def rule(self) -> str:
        return str(self.doc["decision"]["rule"])

    @property
    def order(self) -> str:
        """The augmentation order it was tuned in (studio.augment.ORDERS)."""
        return str(self.doc["preprocess"]["order"])

    @property
    def n_rand(self) -> int:
        return int(self.doc["augmentation"]["n_rand"])

    @property
    def max_shift(self) -> float:
        return float(self.doc["augmentation"]["max_shift"])

    # -- predicting -----------------------------------------------------------------------------------------
    def predict(self, image: Any) -> Prediction:
        """One decoded uint8 RGB image (or a path) → the state, ±1, the score and its margin to the threshold."""
        return self.predict_batch([image])[0]

    def predict_batch(self, images: Iterable[Any]) -> list[Prediction]:
        return [self.decide(s) for s in self.scores(images)]

    def scores(self, images: Iterable[Any]) -> np.ndarray:
        """The decision score of each image (ITR: mean over copies of v·d; VQA: Σ w_i y_i / Σ w_i); K > 2 states:
        (n, K), each state's score (studio.states)."""
        rgb = [as_rgb(im) for im in images]
        if self.kind == "itr":
            d, spec = self.direction, self.doc["model"]["spec"]
            return itr_image_scores(self.scorer, rgb, self.n_rand, self.max_shift, self.order, d, spec)
        answers = answer_rows(self.scorer, rgb, self.n_rand, self.max_shift, self.order, self.questions)
        shares, valid = shares_from(
            answers, len(rgb), self.n_rand, range(len(self.questions)), self.polarities, self.vqa_score
        )
        return self.vqa_decision_scores(shares, valid)

    def vqa_decision_scores(self, shares: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """VQA shares and valid mask (n, N_Q) → the scores `decide` reads: (n,), or (n, K) with K > 2 states."""
        if self.n_states > 2:
            return st.vqa_state_scores(shares, valid, self.prompt_states, self.n_states, self.weights)
        return dec.vqa_scores(shares, valid, self.weights, self.rule)

    def decide(self, score: Any) -> Prediction:
        """The verdict on one score by studio.decision.verdicts: the rule, the calibration and the band of this
        recognizer's file (a schema-1 file: no p, never unsure, a tie is −1 as it always was). K > 2 states: on
        the (K,) state scores by studio.states.k_verdicts."""
        if self.n_states > 2:
            return self._decide_k(np.asarray(score, dtype=np.float64))
        margin, label, p0, unsure = dec.verdict_of_score(
            score, self.threshold, self.calibration, self.abstain
        )
        state = "unsure" if unsure else (self.states[0] if label == 1 else self.states[1])
        pos, neg = self.states
        probs = None if p0 is None or p0 != p0 else {pos: p0, neg: 1.0 - p0}
        lean = (pos, neg) if (margin if p0 is None else p0 - 0.5) > 0 else (neg, pos)
        return Prediction(state, label, float(score), margin, p0, unsure, probs, lean)

    def _decide_k(self, scores: np.ndarray) -> Prediction:
        state, p, unsure, runner = st.k_verdicts(scores[None, :], self.calibration, self.abstain)
        names = self.states
        filled = np.where(np.isnan(scores), -np.inf, scores)
        top = int(np.argmax(filled))
        lead = (
            float(np.sort(filled)[-1] - np.sort(filled)[-2]) if np.all(np.isfinite(filled)) else float("nan")
        )
        probs = (
            None
            if p is None or np.isnan(p[0]).any()
            else {n: float(v) for n, v in zip(names, p[0], strict=True)}
        )
        unsure_now = bool(unsure[0])
        return Prediction(
            "unsure" if unsure_now else names[int(state[0])],
            0 if unsure_now else int(state[0]) + 1,
            float(filled[top]),
            lead,
            None if probs is None else float(p[0][top]),
            unsure_now,
            probs,
            (names[top], names[int(runner[0])]),
        )


# --- several recognizers ---------------------------------------------------------------------------------------


class RecognizerSet:
    """Several recognizers over the same camera images, each model's image encoder run once per image copy.

    Recognizers that share a model and an augmentation (N_rand, max_shift) share the copies and the encoder pass;
    ITR ones then differ only by their direction, so a set of ten costs about what one costs.
    """

    def __init__(self, recognizers: Mapping[str, Recognizer]):
        if not recognizers:
            raise ValueError("a RecognizerSet needs at least one recognizer")
        self.recognizers = dict(recognizers)
        groups: dict[tuple, list[str]] = {}
        for name, r in self.recognizers.items():
            groups.setdefault((id(r.scorer), r.kind, r.n_rand, r.max_shift, r.order), []).append(name)
        self._groups = list(groups.values())

    @classmethod
    def load(
        cls,
        paths: Sequence[str | os.PathLike] | Mapping[str, str | os.PathLike],
        *,
        device: str | None = None,
        allow_weights_mismatch: bool = False,
        backend: str | None = None,
        threads: int | None = None,
        trust_onnx: bool = False,
    ) -> RecognizerSet:
        """Load recognizer files (names: the mapping's keys, else the file stems), one scorer per model spec.

        backend, threads and trust_onnx as for Recognizer.load."""
        items = list(paths.items()) if isinstance(paths, Mapping) else [(Path(p).stem, p) for p in paths]
        names = [n for n, _ in items]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(
                f"two recognizers are both named {dup[0]!r}; pass a mapping name → path to tell them apart"
            )
        out = {}
        for name, path in items:
            doc = load_document(path)
            if is_continuous(doc):
                raise RecognizerError(
                    f"{path}: a continuous (progress) recognizer; a RecognizerSet holds discrete ones: load it with "
                    "Recognizer.load and track it with studio.runtime.progress.ProgressTracker"
                )
            try:
                scorer = scorer_for(
                    migrate(doc), device, backend, Path(path).parent, threads=threads, trust_onnx=trust_onnx
                )
                out[name] = Recognizer.from_document(
                    doc, scorer=scorer, name=name, allow_weights_mismatch=allow_weights_mismatch
                )
            except RecognizerError as err:
                raise RecognizerError(f"{path}: {err}") from None
        return cls(out)

    def __len__(self) -> int:
        return len(self.recognizers)

    def predict(self, image: Any) -> dict[str, Prediction]:
        return self.predict_batch([image])[0]

    def predict_batch(self, images: Iterable[Any]) -> list[dict[str, Prediction]]:
        """One dict name → Prediction per image, in the order the recognizers were given."""
        rgb = [as_rgb(im) for im in images]
        scores: dict[str, np.ndarray] = {}
        for names in self._groups:
            scores.update(self._group_scores(names, rgb))
        return [
            {name: self.recognizers[name].decide(scores[name][j]) for name in self.recognizers}
            for j in range(len(rgb))
        ]

    def _group_scores(self, names: list[str], rgb: list[np.ndarray]) -> dict[str, np.ndarray]:
        first = self.recognizers[names[0]]
        if first.kind == "itr":
            emb = image_embeddings(first.scorer, rgb, first.n_rand, first.max_shift, first.order)
            for n in names:
                check_dim(emb, self.recognizers[n].direction, first.doc["model"]["spec"])
            # one column per binary recognizer, K columns per K-state one: one product for all of them
            columns = [self.recognizers[n].direction.reshape(emb.shape[-1], -1) for n in names]
            all_scores = (emb @ np.concatenate(columns, axis=1)).mean(axis=1)  # (n, Σ columns)
            out, at = {}, 0
            for n, c in zip(names, columns, strict=True):
                width = c.shape[1]
                out[n] = (
                    all_scores[:, at] if self.recognizers[n].n_states == 2 else all_scores[:, at : at + width]
                )
                at += width
            return out
        union: list[str] = []
        for n in names:
            union += [q for q in self.recognizers[n].questions if q not in union]
        answers = answer_rows(first.scorer, rgb, first.n_rand, first.max_shift, first.order, union)
        out = {}
        for n in names:
            r = self.recognizers[n]
            cols = [union.index(q) for q in r.questions]
            shares, valid = shares_from(answers, len(rgb), r.n_rand, cols, r.polarities, r.vqa_score)
            out[n] = r.vqa_decision_scores(shares, valid)
        return out
