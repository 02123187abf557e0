"""Loaded recognizers and their predictions: load recognizer JSON files and predict states from camera images.

Only numpy, the model libraries (through studio.models) and OpenCV for decoding are needed — never viser, deap or
diskcache, so a robot installs the base package without the studio's extras. Every prediction repeats tuning's
augmentation: N_rand RGB-shifted copies seeded by the image's content hash, so a picture from the training set
scores exactly as it did in the score matrices.

ITR recognizers of the same model share one image-encoder pass (RecognizerSet); each then costs one dot product
per copy with its folded direction. VQA recognizers of the same model share the vision encoder too, and the
union of their questions is asked once.
"""

from __future__ import annotations

import json
import os
import stat
import threading
import warnings
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from studio import decision as dec
from studio import recognizer as rec
from studio.augment import RESIZE_FIRST, SHIFT_FIRST, shift_offsets, shifted_stack
from studio.imageio import check_size, content_hash
from studio.models.answers import implied_p
from studio.recognizer import RecognizerError


class RandomWeightsWarning(UserWarning):
    """A recognizer made with a random-weight model (tiny:*, openclip-random:*) was loaded."""


@dataclass(frozen=True)
class Prediction:
    """label is +1 (the positive state), −1, or 0 when unsure; margin = score − threshold, its sign the leaning.

    p is the calibrated probability of the positive state (None when the recognizer carries no calibration);
    unsure is True on a tie or when p falls inside the recognizer's abstention band, and then state is "unsure"
    and label 0, so code that acts on label == 1 never acts on a coin toss (studio.decision.verdicts).
    """

    state: str
    label: int
    score: float
    margin: float
    p: float | None = None
    unsure: bool = False


def as_rgb(image: Any) -> np.ndarray:
    """A decoded H×W×3 uint8 RGB array from an array or an image path; ValueError says what was wrong.

    Only uint8 is taken: the copies' seed is the hash of the decoded pixels, so a float image would silently get
    other copies than the same picture got at tuning.
    """
    if isinstance(image, (str, os.PathLike)):
        from studio.imageio import read_image

        return read_image(image)
    arr = np.asarray(image)
    if arr.ndim != 3 or arr.shape[2] != 3:
        raise ValueError(f"expected a decoded H×W×3 RGB image, got an array of shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise ValueError(
            f"expected uint8 RGB pixels (as studio.imageio.read_image returns), got {arr.dtype}; "
            "convert with (img * 255).round().astype(np.uint8) if it is float in [0, 1]"
        )
    check_size(arr.shape[1], arr.shape[0], "the image")  # a 300000×1 frame would be resized to gigabytes
    return arr


@dataclass
class Recognizer:
    """One loaded recognizer: its document, the scorer that runs it, and what the decision needs."""

    doc: dict[str, Any]
    scorer: Any
    direction: np.ndarray | None = None  # ITR: (d,) float32
    questions: list[str] = field(default_factory=list)  # VQA
    polarities: np.ndarray | None = None  # VQA
    weights: np.ndarray | None = None  # VQA
    name: str = ""
    calibration: dec.Calibration | None = None
    abstain: dec.Abstain | None = None
    vqa_score: str = "answers"  # VQA: decision.vqa_score, "answers" (yes share) or "p_yes" (mean P(state +1))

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
    ) -> Recognizer:
        """Read, migrate and validate a recognizer file, then load (or reuse) its model and check its weights.

        RecognizerError when the file is unusable or the weights' sha256 differs from the recorded one (unless
        allow_weights_mismatch: then the prompts' tuned weights are applied to a model they were not tuned on).
        backend: "torch" (the model library), "onnx" (the file's exported image tower, run by onnxruntime), or
        None: torch where it is installed, else the ONNX tower when the file has one.
        """
        doc = rec.load_document(path)
        try:
            return cls.from_document(
                doc,
                scorer=scorer,
                device=device,
                allow_weights_mismatch=allow_weights_mismatch,
                name=Path(path).stem,
                backend=backend,
                folder=Path(path).parent,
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
    ) -> Recognizer:
        """folder: where the file lay (its ONNX tower is beside it)."""
        doc = rec.migrate(json.loads(json.dumps(doc)))  # a private copy, in the current layout
        rec.validate(doc)
        if scorer is None:
            scorer = scorer_for(doc, device, backend, folder, allow_weights_mismatch=allow_weights_mismatch)
        _check_scorer(doc, scorer, allow_weights_mismatch)
        out = cls(doc=doc, scorer=scorer, name=name or doc["model_card"].get("project", ""))
        if doc.get("calibration") is not None:
            out.calibration = dec.Calibration.from_json(doc["calibration"])
        if doc.get("abstain") is not None:
            out.abstain = dec.Abstain.from_json(doc["abstain"])
        if doc["kind"] == "itr":
            out.direction = rec.decode_direction(doc["direction"])
        else:
            out.questions = [p["text"] for p in doc["prompts"]]
            out.polarities = np.array([p["polarity"] for p in doc["prompts"]], dtype=np.int64)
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
    def states(self) -> tuple[str, str]:
        return self.doc["states"]["positive"], self.doc["states"]["negative"]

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
        """The decision score of each image (ITR: mean over copies of v·d; VQA: Σ w_i y_i / Σ w_i)."""
        rgb = [as_rgb(im) for im in images]
        if self.kind == "itr":
            emb = image_embeddings(self.scorer, rgb, self.n_rand, self.max_shift, self.order)
            _check_dim(emb, self.direction, self.doc["model"]["spec"])
            return rec.itr_scores(emb, self.direction)
        answers = answer_rows(self.scorer, rgb, self.n_rand, self.max_shift, self.order, self.questions)
        shares, valid = _shares_from(
            answers, len(rgb), self.n_rand, range(len(self.questions)), self.polarities, self.vqa_score
        )
        return dec.vqa_scores(shares, valid, self.weights, self.rule)

    def decide(self, score: float) -> Prediction:
        """The verdict on one score by studio.decision.verdicts: the rule, the calibration and the band of this
        recognizer's file (a schema-1 file: no p, never unsure, a tie is −1 as it always was)."""
        margin = float(score) - self.threshold
        labels, p, unsure = dec.verdicts(np.array([margin]), self.calibration, self.abstain)
        label = int(labels[0])
        state = "unsure" if unsure[0] else (self.states[0] if label == 1 else self.states[1])
        return Prediction(
            state, label, float(score), margin, None if p is None else float(p[0]), bool(unsure[0])
        )


_SCORERS: dict[tuple[str, str | None], Any] = {}
_SCORERS_LOCK = threading.Lock()  # two threads loading the same model at once would hold two copies of it


def shared_scorer(spec: str, device: str | None = None) -> Any:
    """One loaded model per (spec, device) in this process: three recognizers of one model hold one copy of it."""
    key = (spec, device)
    with _SCORERS_LOCK:
        if key not in _SCORERS:
            from studio.models import create_scorer

            _SCORERS[key] = create_scorer(spec, device=device)
        return _SCORERS[key]


def _check_local_weights(spec: str, want: str, allow_mismatch: bool) -> None:
    """A recognizer may come from anywhere, and its spec may name weights by path (openclip:ARCH/FILE,
    hf-*:DIR): refuse a missing or special file, and weights whose sha256 is not the recorded one, before a model
    library opens them."""
    from studio.models.weights import CHECKPOINT_SUFFIXES, sha256_weights

    backend, _, target = spec.partition(":")
    if backend == "openclip":
        target = target.partition("/")[2]
        if "/" not in target:
            return  # a pretrained tag, not a path
    elif not (backend.startswith("hf-") and target.startswith(("/", ".", "~"))):
        return
    path = Path(target).expanduser()
    if not path.exists():
        raise RecognizerError(f"model spec {spec!r} names {path}: no such file or folder")
    files = [path] if not path.is_dir() else [p for p in path.iterdir() if p.suffix in CHECKPOINT_SUFFIXES]
    for f in files:
        if not f.is_dir() and not stat.S_ISREG(os.stat(f).st_mode):
            raise RecognizerError(f"model spec {spec!r}: {f} is not a regular file")
    if allow_mismatch or (backend == "openclip") == path.is_dir():
        return  # an open_clip folder's checkpoint, or a file for hf-*: the loader finds or refuses it
    try:
        have = sha256_weights(path)
    except OSError as err:
        raise RecognizerError(f"model spec {spec!r}: {path} cannot be read ({err})") from None
    if have != want:
        raise RecognizerError(
            f"the weights {path} named by model spec {spec!r} have sha256 {have[:12]}…, but the recognizer was "
            f"tuned with weights {want[:12]}… ('model.weights_sha256'); nothing was loaded. Use the same weights, "
            "or pass allow_weights_mismatch=True (`studio predict --allow-weights-mismatch`) to load them anyway"
        )


BACKENDS = ("torch", "onnx")


def _torch_missing() -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec("torch") is None
    except (ImportError, ValueError):  # a blocked or half-removed torch counts as missing
        return True


def scorer_for(
    doc: Mapping[str, Any],
    device: str | None = None,
    backend: str | None = None,
    folder: str | os.PathLike | None = None,
    *,
    allow_weights_mismatch: bool = False,
) -> Any:
    """The scorer a (migrated) recognizer document runs on: its model through torch, or its ONNX tower."""
    if backend not in (None, *BACKENDS):
        raise RecognizerError(
            f"backend must be one of {', '.join(BACKENDS)} (or None to choose), not {backend!r}"
        )
    has_onnx = doc.get("onnx") is not None
    if backend == "onnx" or (backend is None and has_onnx and _torch_missing()):
        if not has_onnx:
            raise RecognizerError(
                "backend 'onnx' needs an ONNX image tower, and this recognizer has none ('onnx' field): export it "
                "with `studio export PROJECT -o FILE.json --onnx` (ITR recognizers of order resize-then-shift)"
            )
        path = Path(folder or ".") / doc["onnx"]["file"]
        key = (f"onnx:{path.resolve()}|{doc['onnx']['sha256']}", None)
        if key not in _SCORERS:
            from studio.models import BACKENDS as _registry
            from studio.models import MissingLibraryError, onnx_backend

            missing = _registry["onnx"].missing_module()
            if missing:
                raise MissingLibraryError(f"onnx:{path}", missing, "onnx")
            try:
                _SCORERS[key] = onnx_backend.load(path, expect_sha256=doc["onnx"]["sha256"])
            except (FileNotFoundError, RuntimeError) as err:
                raise RecognizerError(str(err)) from None
        return _SCORERS[key]
    _check_local_weights(doc["model"]["spec"], doc["model"]["weights_sha256"], allow_weights_mismatch)
    return shared_scorer(doc["model"]["spec"], device)


def _check_scorer(doc: Mapping[str, Any], scorer: Any, allow_weights_mismatch: bool) -> None:
    if scorer.kind != doc["kind"]:
        raise RecognizerError(
            f"the recognizer is {doc['kind']} but model {scorer.spec!r} is {scorer.kind}; load it with its own model "
            f"({doc['model']['spec']!r})"
        )
    want, have = doc["model"]["weights_sha256"], scorer.weights_sha256
    if want != have and not allow_weights_mismatch:
        raise RecognizerError(
            f"the weights of model {doc['model']['spec']!r} here have sha256 {have[:12]}…, but the recognizer was "
            f"tuned with weights {want[:12]}… ('model.weights_sha256'). Its prompt weights belong to those weights: "
            "install the same weights, or re-tune and export with these, or pass allow_weights_mismatch=True "
            "(`studio predict --allow-weights-mismatch`) to predict anyway"
        )
    have_pre = json.loads(json.dumps(scorer.preprocess_contract(doc["preprocess"]["order"])))
    if have_pre != doc["preprocess"]:
        changed = sorted(
            k for k in set(have_pre) | set(doc["preprocess"]) if have_pre.get(k) != doc["preprocess"].get(k)
        )
        raise RecognizerError(
            f"model {doc['model']['spec']!r} here preprocesses images differently from the tuning run (field "
            f"'preprocess', keys {', '.join(changed)}); predictions would not match the tuned scores — re-export "
            "the recognizer with this version of State Studio"
        )


def _check_dim(emb: np.ndarray, direction: np.ndarray, spec: str) -> None:
    if emb.shape[0] and emb.shape[-1] != direction.shape[0]:
        raise RecognizerError(
            f"'direction.dim' is {direction.shape[0]} but model {spec!r} embeds images into {emb.shape[-1]} "
            "dimensions: the recognizer was made for another model"
        )


# --- the stages, shared by Recognizer and RecognizerSet (and timed one by one in studio.bench.runtime) -----------


def copies_for(images: Sequence[np.ndarray], n_rand: int, max_shift: float) -> list[list[np.ndarray]]:
    """Each image's N_rand RGB-shifted float copies, seeded by its content hash as at tuning.

    Bit-identical to studio.augment.rgb_shift_copies (a test checks it) but about 3× quicker on a camera frame:
    the same float32 operations in the same order, on rows of W×3 values so the per-channel offset broadcasts
    along contiguous memory, all copies at once.
    """
    return [list(shifted_stack(im, shift_offsets(content_hash(im), n_rand, max_shift))) for im in images]


def image_embeddings(
    scorer: Any, rgb: Sequence[np.ndarray], n_rand: int, max_shift: float, order: str = SHIFT_FIRST
) -> np.ndarray:
    """(n, n_rand, d) embeddings of the images' copies in the recognizer's augmentation order, in one batched
    forward. resize-then-shift: the model inputs from studio.models.preprocess.resize_first_inputs, the
    function the scorer's tuning used, so parity with the score matrices is exact."""
    if order == RESIZE_FIRST:
        from studio.models.preprocess import resize_first_inputs

        if not rgb:
            return np.zeros((0, n_rand, 0), np.float32)
        emb = np.asarray(
            scorer.embed_inputs(resize_first_inputs(scorer.preprocess, rgb, n_rand, max_shift)), np.float32
        )
        return emb.reshape(len(rgb), n_rand, emb.shape[-1])
    return embed_copies(scorer, copies_for(rgb, n_rand, max_shift), n_rand)


def answer_rows(
    scorer: Any,
    rgb: Sequence[np.ndarray],
    n_rand: int,
    max_shift: float,
    order: str,
    questions: Sequence[str],
) -> list:
    """studio.models.Answer objects [copy of any image][question] in the recognizer's augmentation order, the
    vision encoder run once per copy (answers and P(yes) both: `decision.vqa_score` picks which is read)."""
    if order == RESIZE_FIRST:
        from studio.models.preprocess import resize_first_inputs

        if not rgb:
            return []
        features = scorer.encode_inputs(resize_first_inputs(scorer.preprocess, rgb, n_rand, max_shift))
        return scorer.answer(features, list(questions))
    return vqa_answer_rows(scorer, copies_for(rgb, n_rand, max_shift), questions)


def parsed_answers(
    scorer: Any,
    rgb: Sequence[np.ndarray],
    n_rand: int,
    max_shift: float,
    order: str,
    questions: Sequence[str],
) -> list[list[str]]:
    """Parsed answers [copy of any image][question] in the recognizer's augmentation order."""
    return [[a.parsed for a in row] for row in answer_rows(scorer, rgb, n_rand, max_shift, order, questions)]


def embed_copies(scorer: Any, copies: Sequence[Sequence[np.ndarray]], n_rand: int) -> np.ndarray:
    """(n, n_rand, d) embeddings in one encoder call for all copies of all images."""
    flat = [c for cs in copies for c in cs]
    if not flat:
        return np.zeros((0, n_rand, 0), np.float32)
    emb = np.asarray(scorer.embed_images(flat), dtype=np.float32)
    return emb.reshape(len(copies), n_rand, emb.shape[-1])


def vqa_answer_rows(scorer: Any, copies: Sequence[Sequence[np.ndarray]], questions: Sequence[str]) -> list:
    """studio.models.Answer objects [copy of any image][question], the vision encoder run once per copy."""
    flat = [c for cs in copies for c in cs]
    if not flat:
        return []
    features = scorer.encode_images(flat)
    return scorer.answer(features, list(questions))


def vqa_answers(
    scorer: Any, copies: Sequence[Sequence[np.ndarray]], questions: Sequence[str]
) -> list[list[str]]:
    """Parsed answers [copy of any image][question], the vision encoder run once per copy."""
    return [[a.parsed for a in row] for row in vqa_answer_rows(scorer, copies, questions)]


def vqa_shares(
    scorer: Any,
    copies: Sequence[Sequence[np.ndarray]],
    n_rand: int,
    questions: Sequence[str],
    polarities: Sequence[int],
    *,
    vqa_score: str = "answers",
) -> np.ndarray:
    """(n, n_q) y_i per image: the share of valid answers implying +1 (0 where a question got no valid answer),
    or (p_yes) the mean P(state +1)."""
    answers = vqa_answer_rows(scorer, copies, questions)
    return _shares_from(answers, len(copies), n_rand, list(range(len(questions))), polarities, vqa_score)[0]


def _shares_from(
    answers: list,
    n: int,
    n_rand: int,
    cols: Sequence[int],
    polarities: Sequence[int],
    vqa_score: str = "answers",
) -> tuple[np.ndarray, np.ndarray]:
    """(n, n_q) shares and the valid mask; P(yes) is always defined, so under p_yes every question is valid."""
    cols = list(cols)
    out = np.zeros((n, len(cols)))
    valid = np.zeros((n, len(cols)), bool)
    for j in range(n):
        rows = [[answers[j * n_rand + k][c] for c in cols] for k in range(n_rand)]
        if (
            vqa_score == "p_yes"
        ):  # as studio.objective reads P(yes) at tuning: mean over copies of P(state +1)
            p = np.array([[a.p_yes for a in row] for row in rows], dtype=np.float64)
            out[j] = implied_p(p, np.asarray(polarities)[None, :]).mean(axis=0)
            valid[j] = True
            continue
        try:
            out[j], valid[j] = dec.shares_and_valid([[a.parsed for a in row] for row in rows], polarities)
        except dec.DecisionError as err:
            raise RecognizerError(str(err)) from None
    return out, valid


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
    ) -> RecognizerSet:
        """Load recognizer files (names: the mapping's keys, else the file stems), one scorer per model spec."""
        items = list(paths.items()) if isinstance(paths, Mapping) else [(Path(p).stem, p) for p in paths]
        names = [n for n, _ in items]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(
                f"two recognizers are both named {dup[0]!r}; pass a mapping name → path to tell them apart"
            )
        out = {}
        for name, path in items:
            doc = rec.load_document(path)
            try:
                scorer = scorer_for(rec.migrate(doc), device, backend, Path(path).parent)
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
                _check_dim(emb, self.recognizers[n].direction, first.doc["model"]["spec"])
            directions = np.stack([self.recognizers[n].direction for n in names], axis=1)  # (d, R)
            all_scores = (emb @ directions).mean(axis=1)  # (n, R)
            return {n: all_scores[:, i] for i, n in enumerate(names)}
        union: list[str] = []
        for n in names:
            union += [q for q in self.recognizers[n].questions if q not in union]
        answers = answer_rows(first.scorer, rgb, first.n_rand, first.max_shift, first.order, union)
        out = {}
        for n in names:
            r = self.recognizers[n]
            cols = [union.index(q) for q in r.questions]
            shares, valid = _shares_from(answers, len(rgb), r.n_rand, cols, r.polarities, r.vqa_score)
            out[n] = dec.vqa_scores(shares, valid, r.weights, r.rule)
        return out
