"""The stages of a prediction, shared by Recognizer and RecognizerSet and timed one by one in studio.bench.runtime.

A decoded uint8 RGB image in; its N_rand RGB-shifted copies seeded by its content hash, in the recognizer's
augmentation order; the batched image embeddings (ITR) or the answers to every question (VQA); and for VQA the
per-question shares the decision rule weighs. Each repeats what tuning did, so a training image scores here
exactly as it did in the score matrices.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from studio import decision as dec
from studio.augment import SHIFT_FIRST, resizes_first, shift_offsets, shifted_stack
from studio.imageio import check_size, content_hash
from studio.models.answers import implied_p
from studio.recognizer.format import RecognizerError, itr_scores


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


def check_dim(emb: np.ndarray, direction: np.ndarray, spec: str) -> None:
    """Refuse a direction of another length than the model's embeddings: the dot product would fail or mislead."""
    if emb.shape[0] and emb.shape[-1] != direction.shape[0]:
        raise RecognizerError(
            f"'direction.dim' is {direction.shape[0]} but model {spec!r} embeds images into {emb.shape[-1]} "
            "dimensions: the recognizer was made for another model"
        )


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
    forward. The resize-first orders: the model inputs from studio.models.preprocess.resize_first_inputs, the
    function the scorer's tuning used, so parity with the score matrices is exact."""
    if resizes_first(order):
        from studio.models.preprocess import resize_first_inputs

        if not rgb:
            return np.zeros((0, n_rand, 0), np.float32)
        emb = np.asarray(
            scorer.embed_inputs(resize_first_inputs(scorer.preprocess, rgb, n_rand, max_shift, order)),
            np.float32,
        )
        return emb.reshape(len(rgb), n_rand, emb.shape[-1])
    return embed_copies(scorer, copies_for(rgb, n_rand, max_shift), n_rand)


def itr_image_scores(
    scorer: Any,
    images: Sequence[Any],
    n_rand: int,
    max_shift: float,
    order: str,
    direction: np.ndarray,
    spec: str,
) -> np.ndarray:
    """ITR images → the mean over copies of v·d with a folded `direction`: (n,), or (n, K) for K directions. The
    discrete and the continuous recognizer score an image with this one function, so their scores cannot part."""
    rgb = [as_rgb(im) for im in images]
    emb = image_embeddings(scorer, rgb, n_rand, max_shift, order)
    check_dim(emb, direction, spec)
    return itr_scores(emb, direction)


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
    if resizes_first(order):
        from studio.models.preprocess import resize_first_inputs

        if not rgb:
            return []
        features = scorer.encode_inputs(resize_first_inputs(scorer.preprocess, rgb, n_rand, max_shift, order))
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
    return shares_from(answers, len(copies), n_rand, list(range(len(questions))), polarities, vqa_score)[0]


def shares_from(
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
        ):  # as studio.tuning.objective reads P(yes) at tuning: mean over copies of P(state +1)
            p = np.array([[a.p_yes for a in row] for row in rows], dtype=np.float64)
            out[j] = implied_p(p, np.asarray(polarities)[None, :]).mean(axis=0)
            valid[j] = True
            continue
        try:
            out[j], valid[j] = dec.shares_and_valid([[a.parsed for a in row] for row in rows], polarities)
        except dec.DecisionError as err:
            raise RecognizerError(str(err)) from None
    return out, valid
