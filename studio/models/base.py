"""What every scorer offers, whatever library is behind it: the runtime, the cache and the app code against this.

Scorers take float32 H×W×3 RGB images in [0, 1] that are already RGB-shifted (studio.augment) and apply the
model's own preprocessing themselves, so tuning and prediction on the robot see exactly the same pixels.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, Literal

import numpy as np

from studio.models.preprocess import ImagePreprocess

RANDOM_WEIGHTS_NOTE = "random weights (a tiny test model): its scores and accuracies mean nothing"


@dataclass(frozen=True)
class Answer:
    """One VQA answer: the generated text, its parse, and P(yes) against "no" at the first decoding step."""

    text: str
    parsed: Literal["yes", "no", "invalid"]
    p_yes: float


@dataclass
class VisionFeatures:
    """The vision side of a VQA model for a batch of image copies, computed once and reused for every question.

    `tensor` is whatever the language side needs (BLIP: image_embeds; BLIP-2: the projected query tokens), on the
    scorer's device; `owner` is the cache identity of the scorer that made it, so features are never fed to
    another model by mistake.
    """

    tensor: Any
    owner: str

    def __len__(self) -> int:
        return int(self.tensor.shape[0])


class ModelLoadError(RuntimeError):
    """Weights were found but the library could not load them: truncated, corrupt, or for another architecture."""


class PromptTooLongError(ValueError):
    """A prompt longer than the model's text context: the model would truncate it (or fail), so two prompts
    differing only past the limit would score the same and the GA's weights on them would mean nothing."""


class loading:
    """Turn a library's failure to load found weights into one message that names the model and the path."""

    def __init__(self, spec: str, path: Any):
        self.spec, self.path = spec, path

    def __enter__(self) -> None:
        return None

    def __exit__(self, exc_type, err, tb) -> bool:
        if err is None or not isinstance(err, Exception) or isinstance(err, ModelLoadError):
            return False
        first = (str(err).strip().splitlines() or [""])[0]
        raise ModelLoadError(
            f"model '{self.spec}': the weights at {self.path} were found but cannot be loaded "
            f"({type(err).__name__}: {first}). They may be incomplete or corrupt, or made for another "
            "architecture: copy them again, or check the spec (`studio models` lists the known ones)."
        ) from err


def pick_device(device: str | None) -> str:
    """The requested device, else the GPU when there is one, else the CPU."""
    import torch

    if device:
        if device.startswith("cuda") and not torch.cuda.is_available():
            # said here, before loading: inside a library's load it would read like broken weights
            raise ValueError(
                f"device {device!r}: no CUDA GPU is usable on this machine; use cpu, or leave it out"
            )
        return device
    return "cuda" if torch.cuda.is_available() else "cpu"


def as_float_images(images: Sequence[np.ndarray]) -> list[np.ndarray]:
    """Check the scorer input contract (H×W×3 float in [0, 1]) and fail with a message that says what was wrong."""
    out = []
    for i, img in enumerate(images):
        arr = np.asarray(img)
        if arr.ndim != 3 or arr.shape[2] != 3:
            raise ValueError(f"image {i}: expected an H×W×3 RGB array, got shape {arr.shape}")
        if arr.dtype == np.uint8:
            raise ValueError(
                f"image {i}: got uint8; scorers take float32 RGB in [0, 1] (use studio.augment.rgb_shift_copies, "
                "or divide by 255)"
            )
        out.append(np.ascontiguousarray(arr, dtype=np.float32))
    return out


def as_input_tensor(x):
    """Preprocessed model inputs as a float32 torch tensor (None stays None: no images)."""
    if x is None or not hasattr(x, "shape") or len(x) == 0:
        return None
    import torch

    return x if isinstance(x, torch.Tensor) else torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))


@dataclass
class Scorer:
    """Fields shared by both kinds. `backend_info` holds what identifies the model besides its weights."""

    spec: str
    weights_sha256: str
    device: str
    preprocess: ImagePreprocess
    random_weights: bool = False
    description: str = ""
    backend_info: dict = field(default_factory=dict)

    kind: ClassVar[str] = "?"

    @property
    def text_context(self) -> int | None:
        """How many tokens of text the model reads (special tokens included); None: no limit worth checking (a
        chat VLM's thousands of tokens) or no text side (an ONNX image tower). Beyond it text is truncated."""
        return None

    def text_tokens(self, texts: Sequence[str]) -> list[int]:
        """How many tokens each text takes as the model reads it, counted without truncation (the same special
        tokens and, for VQA, the same prompt around the question as scoring uses)."""
        raise NotImplementedError(f"model '{self.spec}' cannot count text tokens")

    def preprocess_contract(self, order: str | None = None) -> dict:
        """Colour order, resize/crop and mean/std actually applied in an augmentation order (studio.augment.ORDERS):
        the recognizer JSON records this. None: the shift-first contract as it was before the orders existed."""
        return self.preprocess.contract(order)

    def cache_identity(self) -> str:
        """A key for the score cache: the weights, the architecture and every setting that changes an output.

        The spec string is left out on purpose, so moving a weights folder or naming the same file two ways does
        not throw the cache away.
        """
        blob = json.dumps(
            {
                "kind": self.kind,
                "weights_sha256": self.weights_sha256,
                "backend": self.backend_info,
                "preprocess": self.preprocess_contract(),
            },
            sort_keys=True,
        )
        return hashlib.sha256(blob.encode()).hexdigest()[:32]

    def card(self) -> dict:
        """What a report or the recognizer JSON says about the model."""
        card = {
            "spec": self.spec,
            "kind": self.kind,
            "weights_sha256": self.weights_sha256,
            "description": self.description,
            "random_weights": self.random_weights,
            "preprocess": self.preprocess_contract(),
        }
        if self.random_weights:
            card["warning"] = RANDOM_WEIGHTS_NOTE
        return card


class ITRScorer(Scorer):
    """Image-text retrieval: images and texts into one space of L2-normalised float32 vectors."""

    kind: ClassVar[str] = "itr"

    def embed_images(self, images: Sequence[np.ndarray]) -> np.ndarray:  # (n, d)
        raise NotImplementedError

    def embed_inputs(self, inputs: Any) -> np.ndarray:  # (n, 3, H, W) preprocessed → (n, d)
        raise NotImplementedError

    def embed_texts(self, texts: Sequence[str]) -> np.ndarray:  # (m, d)
        raise NotImplementedError


class VQAScorer(Scorer):
    """Yes/no visual question answering, vision encoded once per image copy."""

    kind: ClassVar[str] = "vqa"

    def encode_images(self, images: Sequence[np.ndarray]) -> VisionFeatures:
        raise NotImplementedError

    def encode_inputs(self, inputs: Any) -> VisionFeatures:  # (n, 3, H, W) preprocessed
        raise NotImplementedError

    def answer(self, features: VisionFeatures, questions: Sequence[str]) -> list[list[Answer]]:
        """Answers indexed [image][question]."""
        raise NotImplementedError

    def _check_features(self, features: VisionFeatures) -> None:
        if features.owner != self.cache_identity():
            raise ValueError(
                "these vision features were made by another model; encode the images with this one"
            )


def too_long(scorer: Any, texts: Sequence[str]) -> list[tuple[str, int]]:
    """(text, tokens) for each distinct text beyond the scorer's text context, in order; [] when all fit or the
    scorer has no limit. Duck-typed (getattr), so a runtime scorer without these members is never refused."""
    limit = getattr(scorer, "text_context", None)
    if limit is None or not texts:
        return []
    unique = list(dict.fromkeys(texts))
    # remembered on the scorer: the app re-scores from the cache on every label click, and 5 000 prompts take
    # ~0.3 s to tokenize; a text's count never changes for one loaded model
    memo = getattr(scorer, "_text_token_counts", None)
    if not isinstance(memo, dict) or len(memo) > 100_000:
        memo = {}
        try:
            scorer._text_token_counts = memo
        except AttributeError:  # a scorer with __slots__: count every time
            pass
    todo = [t for t in unique if t not in memo]
    if todo:
        memo.update(zip(todo, (int(n) for n in scorer.text_tokens(todo)), strict=True))
    return [(t, memo[t]) for t in unique if memo[t] > int(limit)]


SCORING_FIX = (
    "Shorten the template (fewer or shorter words per slot), then score again; nothing was scored or cached"
)


def check_text_context(
    scorer: Any,
    texts: Sequence[str],
    what: str = "prompt",
    fix: str = SCORING_FIX,
    error: type[Exception] | None = None,
) -> None:
    """Refuse texts the model would truncate, naming them, their token counts, the limit and what to do.

    Called once per scoring run (studio.scoring.scores.compute_scores) before anything is computed or cached, and where a
    VQA recognizer meets its model in the runtime (there with its own `fix` and `error` type)."""
    over = too_long(scorer, texts)
    if not over:
        return
    limit = int(scorer.text_context)
    shown = "; ".join(f"{t[:80]!r}{'…' if len(t) > 80 else ''} is {n} tokens" for t, n in over[:3])
    more = f" (and {len(over) - 3} more)" if len(over) > 3 else ""
    raise (error or PromptTooLongError)(
        f"{len(over)} {what}{'s are' if len(over) > 1 else ' is'} longer than the text context of model "
        f"'{scorer.spec}' ({limit} tokens, special tokens included): {shown}{more}. The model would cut them off (or fail), "
        f"so prompts that differ only past the limit would score the same. {fix}"
    )


def l2_normalise(x):
    """Unit rows in float32; a zero row stays zero instead of turning into NaN."""

    x = x.float()
    return x / x.norm(dim=-1, keepdim=True).clamp_min(1e-12)


def chunks(n: int, size: int):
    for start in range(0, n, size):
        yield start, min(n, start + size)


def torch_inference(fn):
    """Run a scorer method under torch.inference_mode(): no autograd bookkeeping, deterministic in eval mode."""
    import functools

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        import torch

        with torch.inference_mode():
            return fn(*args, **kwargs)

    return wrapper


class quiet_transformers:
    """No "Loading weights" / "Writing model shards" bars from transformers: the CLI shows its own progress."""

    def __enter__(self):
        from transformers.utils import logging as hf_logging

        self.was = hf_logging.is_progress_bar_enabled()
        hf_logging.disable_progress_bar()

    def __exit__(self, *exc):
        from transformers.utils import logging as hf_logging

        if self.was:
            hf_logging.enable_progress_bar()
        return False
