"""Score matrices of the paper from a disk cache of label-free model outputs.

The cache (diskcache) holds only what does not depend on labels, so relabelling or re-splitting images never
invalidates or corrupts anything:
    ITR  image embedding per (model, image content hash, RGBShift settings, copy index); text embedding per
         (model, text)
    VQA  answer text, parse and P(yes) per (model, image content hash, RGBShift settings, copy index, question)
"model" is the scorer's cache_identity(): weights sha256, architecture and preprocessing. Only missing entries
are computed. From them, at tuning time:
    b_ij = mean over copies of v_jk · q_i                                 (ITRScores.b, images × prompts)
    s_ij = share of valid answers whose implied state is +1               (VQAScores.s)
           ("yes" implies the question's polarity p_i, "no" implies −p_i)
and a_ij = s_ij if A_j = +1 else 1 − s_ij, 0 where all answers are invalid (VQAScores.a(labels)).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from studio.augment import MAX_SHIFT, N_RAND, SHIFT_FIRST, copy_settings, resizes_first, rgb_shift_copies
from studio.imageio import content_hash, read_image
from studio.models.answers import implied_state, parse_answer
from studio.models.base import check_text_context
from studio.models.gpu import copy_batch
from studio.scoring.cache import (
    CacheEntryUnfit,
    CacheRefused,
    data_disk_class,
    open_cache,
)

if TYPE_CHECKING:
    from studio.models import ITRScorer, VQAScorer
    from studio.prompts import Prompt

Progress = Callable[[int, int], None]

#: at most this many image copies are held decoded and shifted at once
COPY_BATCH = 16
#: a first run decodes each file to hash it; up to this many bytes of those decoded images are kept for the model
#: work that follows, so they are not decoded twice (a 640×480 photo is 0.9 MB)
HOLD_DECODED_BYTES = 256 << 20


@dataclass
class ITRScores:
    prompts: list
    image_ids: list[str]
    b: np.ndarray  # (N_V, N_Q) mean cosine over copies
    embeddings: np.ndarray  # (N_V, N_rand, d) image embeddings of the copies
    text_embeddings: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.float32))  # (N_Q, d)
    model_spec: str = ""
    weights_sha256: str = ""
    random_weights: bool = False
    kind: str = "itr"


@dataclass
class VQAScores:
    prompts: list
    image_ids: list[str]
    s: np.ndarray  # (N_V, N_Q) share of valid answers implying state +1 (0 where none is valid)
    valid: np.ndarray  # (N_V, N_Q) bool: at least one valid answer among the copies
    p_yes: np.ndarray  # (N_V, N_Q) mean over copies of P(yes) against "no" at the first decoding step
    n_valid: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int64))  # (N_V, N_Q)
    answers: list = field(default_factory=list)  # [image][question] → list of answer texts, one per copy
    model_spec: str = ""
    weights_sha256: str = ""
    random_weights: bool = False
    kind: str = "vqa"

    def a(self, labels: np.ndarray) -> np.ndarray:
        """The paper's a_ij for images labelled ±1: s if the label is +1, else 1 − s; 0 where nothing is valid."""
        labels = np.asarray(labels).reshape(-1, 1)
        out = np.where(labels > 0, self.s, 1.0 - self.s)
        return np.where(self.valid, out, 0.0)


def _key(*parts: Any) -> str:
    return "|".join(str(p) for p in parts)


@dataclass
class _Image:
    image_id: str
    source: Any
    hash: str
    rgb: np.ndarray | None = None

    def pixels(self) -> np.ndarray:
        if isinstance(self.source, np.ndarray):
            return self.source
        if self.rgb is None:
            self.rgb = read_image(self.source)
        return self.rgb


def _load_images(images: Sequence[tuple[str, Any]], store) -> list[_Image]:
    """Content hashes of the images; for files, remembered by (path, size, mtime, inode, ctime) so a rerun decodes
    nothing. A file decoded here for its hash keeps its pixels (within HOLD_DECODED_BYTES) for the copies."""
    out = []
    held = 0
    for image_id, src in images:
        if isinstance(src, np.ndarray):
            if src.dtype != np.uint8:
                raise ValueError(f"image {image_id!r}: arrays must be uint8 RGB (0..255), got {src.dtype}")
            out.append(_Image(str(image_id), src, content_hash(src), src))
            continue
        path = Path(src)
        try:
            st = path.stat()
        except OSError as err:
            raise FileNotFoundError(
                f"image {image_id!r}: {path} cannot be read ({err.strerror or err})"
            ) from err
        # inode and ctime too: `cp -p` or `rsync -t` rewrites a file keeping its size and mtime, never its ctime
        memo = _key("file-hash", path.resolve(), st.st_size, st.st_mtime_ns, st.st_ino, st.st_ctime_ns)
        digest, rgb = _cached(store, memo, _is_digest), None
        if digest is None:
            rgb = read_image(path)
            digest = content_hash(rgb)
            store.set(memo, digest)
            if held + rgb.nbytes > HOLD_DECODED_BYTES:
                rgb = None
            else:
                held += rgb.nbytes
        out.append(_Image(str(image_id), path, digest, rgb))
    return out


@dataclass
class CopyBatch:
    """One model call's worth of work: (image index, copy index) pairs, image after image, at most COPY_BATCH;
    for VQA the questions all of them lack. Back ends get the same batches, so their matrices agree."""

    copies: list[tuple[int, int]]
    questions: tuple[str, ...] = ()


@dataclass
class ScoreJob:
    """What a batch map needs besides the batches: the driver's scorer, the images (id, source, content hash)
    and the copy settings. Cache keys never leave compute_scores, so every back end shares them."""

    scorer: Any
    images: list[_Image]
    n_rand: int
    max_shift: float
    order: str = SHIFT_FIRST  # studio.augment.ORDERS: which copies the batches are of


#: the seam a cluster back end swaps in (as DEAP's toolbox.map is swapped for a pool's map): given the job and
#: its batches, yield (batch, outputs) as batches finish, in any order; outputs as score_copies returns them
BatchMap = Callable[[ScoreJob, Iterable[CopyBatch]], Iterable[tuple[CopyBatch, list]]]


def make_copies(
    scorer: ITRScorer | VQAScorer,
    pixels: np.ndarray,
    image_hash: str,
    n_rand: int,
    max_shift: float,
    order: str,
) -> list[np.ndarray]:
    """An image's n_rand copies as score_copies takes them, whichever back end makes them: shifted H×W×3 float
    images (the paper's order, seeded by the image's hash), or (the resize-first orders) the model inputs
    (3, H, W) of the copies of the once-resized image, as the runtime makes them."""
    if resizes_first(order):
        from studio.models.preprocess import resize_first_inputs

        return list(resize_first_inputs(scorer.preprocess, [pixels], n_rand, max_shift, order))
    return rgb_shift_copies(pixels, n_rand=n_rand, max_shift=max_shift, seed_key=image_hash)


def score_copies(
    scorer: ITRScorer | VQAScorer,
    copies: list[np.ndarray],
    questions: Sequence[str],
    order: str = SHIFT_FIRST,
) -> list:
    """The one model call of a batch, whichever back end runs it: per copy, an ITR float32 embedding, or one
    VQA Answer per question. A resize-first order's copies are model inputs already: one batched forward, no
    preprocessing."""
    if resizes_first(order):
        x = np.stack(copies) if copies else np.zeros((0,), np.float32)
        if scorer.kind == "itr":
            return [np.asarray(e, np.float32) for e in scorer.embed_inputs(x)]
        return scorer.answer(scorer.encode_inputs(x), list(questions))
    if scorer.kind == "itr":
        return [np.asarray(e, np.float32) for e in scorer.embed_images(copies)]
    return scorer.answer(scorer.encode_images(copies), list(questions))


def local_map(job: ScoreJob, batches: Iterable[CopyBatch]) -> Iterator[tuple[CopyBatch, list]]:
    """In this process, in order. An image is decoded and shifted once while consecutive batches need it."""
    held: dict[int, list[np.ndarray]] = {}
    for batch in batches:
        need = dict.fromkeys(i for i, _ in batch.copies)
        held = {i: held[i] if i in held else _shifted(job, i) for i in need}
        copies = [held[i][k] for i, k in batch.copies]
        yield batch, score_copies(job.scorer, copies, batch.questions, job.order)


def _shifted(job: ScoreJob, i: int) -> list[np.ndarray]:
    im = job.images[i]
    copies = make_copies(job.scorer, im.pixels(), im.hash, job.n_rand, job.max_shift, job.order)
    im.rgb = None
    return copies


class _Ticker:
    def __init__(self, progress: Progress | None, total: int):
        self.progress, self.total, self.done = progress, total, 0
        self.tick(0)

    def tick(self, n: int) -> None:
        self.done += n
        if self.progress is not None:
            self.progress(self.done, self.total)


def compute_scores(
    scorer: ITRScorer | VQAScorer,
    images: Sequence[tuple[str, Any]],
    prompts: Sequence[Prompt],
    cache: Any = None,
    n_rand: int = N_RAND,
    progress: Progress | None = None,
    *,
    max_shift: float = MAX_SHIFT,
    batch_map: BatchMap = local_map,
    order: str = SHIFT_FIRST,
) -> ITRScores | VQAScores:
    """Fill the cache with whatever is missing for these images and prompts, then build the score matrices.

    images: (image_id, path or uint8 RGB array); prompts: objects with .text and .polarity (studio.prompts.Prompt);
    cache: a diskcache.Cache, a folder for one, or None for the default folder.
    progress(done, total) counts units of model work: image copies and texts (ITR), or (copy, question)
    answers (VQA); it is called once with done=0 first.
    batch_map runs the image copies' model calls (local_map: here; studio.scoring.ray_pool.RayScoring: on Ray); each
    batch's outputs are stored as it lands, so a run stopped half way keeps what finished.
    order: studio.augment.SHIFT_FIRST (the paper's) or a resize-first one (the model's resize once, then the copies of
    the small image: what the runtime does for a recognizer of that order, so the scores match it exactly).
    A prompt beyond the model's text context is a PromptTooLongError (a ValueError) before anything is cached.
    """
    if n_rand < 1:
        raise ValueError(f"n_rand must be at least 1, got {n_rand}")
    prompts = list(prompts)
    # before the cache is opened: a refused run writes nothing, not even an image's content hash
    check_text_context(scorer, [p.text for p in prompts], "question" if scorer.kind == "vqa" else "prompt")
    own = not hasattr(cache, "get")
    if not own and not isinstance(getattr(cache, "disk", None), data_disk_class()):
        raise TypeError(
            "a score cache is opened with studio.scoring.cache.open_cache, whose Disk stores data, not pickles"
        )
    store = open_cache(cache) if own else cache
    try:
        imgs = _load_images(images, store)
        job = ScoreJob(scorer, imgs, n_rand, max_shift, order)
        if scorer.kind == "itr":
            return _itr(job, prompts, store, progress, batch_map)
        return _vqa(job, prompts, store, progress, batch_map)
    finally:
        if own:
            store.close()


_HEX64 = frozenset("0123456789abcdef")
#: The longest embedding a cache entry may hold (the largest towers' are a few thousand numbers).
MAX_EMBEDDING = 65_536


def _is_digest(value: Any) -> bool:
    return isinstance(value, str) and len(value) == 64 and set(value) <= _HEX64


def _is_embedding(value: Any) -> bool:
    return (
        isinstance(value, np.ndarray)
        and value.dtype == np.float32
        and value.ndim == 1
        and 0 < value.size <= MAX_EMBEDDING
        and bool(np.isfinite(value).all())
    )


def _is_answer(value: Any) -> bool:
    """(answer text, parsed, P(yes)) as _vqa stores it (JSON gives it back as a list)."""
    return (
        isinstance(value, (list, tuple))
        and len(value) == 3
        and isinstance(value[0], str)
        and len(value[0]) <= 10_000
        and isinstance(value[2], (int, float))
        and not isinstance(value[2], bool)
        and 0.0 <= value[2] <= 1.0
    )


def _cached(store: Any, key: str, fit: Callable[[Any], bool]) -> Any:
    """The entry at key if it is there and fits (an array of the stored kind, an answer of three fields), else
    None: an entry of the wrong shape (an odd dtype, a .npy header claiming 10¹⁰ floats, a planted value) is
    deleted and so scored again, as if it had never been stored. A pickle is not this: CacheRefused stops."""
    try:
        value = store.get(key)
    except CacheEntryUnfit:
        value = fit  # not None: deleted below
    if value is None:
        return None
    if value is fit or not fit(value):
        del store[key]
        return None
    return value


def _copy_batches(
    wanted: Sequence[tuple[int, int]], questions: tuple[str, ...] = (), size: int = COPY_BATCH
) -> Iterator[CopyBatch]:
    """The wanted (image, copy) pairs, image after image, in batches of `size` (COPY_BATCH; a GPU's memory batch
    when larger: studio.models.gpu.copy_batch)."""
    by_image: dict[int, list[int]] = {}
    for i, k in wanted:
        by_image.setdefault(i, []).append(k)
    flat = [(i, k) for i, ks in by_image.items() for k in ks]
    for start in range(0, len(flat), size):
        yield CopyBatch(flat[start : start + size], questions)


def _itr(job: ScoreJob, prompts, store, progress, batch_map: BatchMap) -> ITRScores:
    scorer, imgs, n_rand = job.scorer, job.images, job.n_rand
    shift_order = (job.max_shift, job.order)
    model = scorer.cache_identity()
    aug = copy_settings(*shift_order)
    img_keys = [[_key("itr-img", model, im.hash, aug, k) for k in range(n_rand)] for im in imgs]
    texts = [p.text for p in prompts]
    unique_texts = list(dict.fromkeys(texts))
    txt_keys = {t: _key("itr-txt", model, t) for t in unique_texts}

    # read once, each checked (an unfit entry is scored again); the matrices are stacked from these
    have: dict[str, np.ndarray] = {}
    for key in [*(k for keys in img_keys for k in keys), *txt_keys.values()]:
        value = _cached(store, key, _is_embedding)
        if value is not None:
            have[key] = value
    if len({v.size for v in have.values()}) > 1:  # entries that disagree: the odd ones out are scored again
        sizes = [v.size for v in have.values()]
        common = max(set(sizes), key=sizes.count)
        for key in [k for k, v in have.items() if v.size != common]:
            del store[key], have[key]
    missing_copies = [
        (i, k) for i, keys in enumerate(img_keys) for k, key in enumerate(keys) if key not in have
    ]
    missing_texts = [t for t in unique_texts if txt_keys[t] not in have]
    ticker = _Ticker(progress, len(missing_copies) + len(missing_texts))

    if missing_texts:
        emb = scorer.embed_texts(missing_texts)
        with store.transact():
            for t, e in zip(missing_texts, emb, strict=True):
                have[txt_keys[t]] = np.asarray(e, np.float32)
                store.set(txt_keys[t], have[txt_keys[t]])
        ticker.tick(len(missing_texts))

    size = copy_batch(scorer, COPY_BATCH)
    for batch, emb in batch_map(job, _copy_batches(missing_copies, size=size)):
        with store.transact():
            for (i, k), e in zip(batch.copies, emb, strict=True):
                have[img_keys[i][k]] = np.asarray(e, np.float32)
                store.set(img_keys[i][k], have[img_keys[i][k]])
        ticker.tick(len(batch.copies))

    if len({v.size for v in have.values()}) > 1:  # cached ones of one size, the model's of another
        raise CacheRefused(
            f"the score cache holds {scorer.spec} embeddings of another length than the model gives; delete the "
            "cache folder or name another one (--cache DIR)"
        )
    text_emb = np.stack([have[txt_keys[t]] for t in texts]) if texts else np.zeros((0, 0), np.float32)
    if imgs:
        image_emb = np.stack([np.stack([have[key] for key in keys]) for keys in img_keys])
    else:
        image_emb = np.zeros((0, n_rand, text_emb.shape[-1] if texts else 0), np.float32)
    if texts and imgs:
        b = np.einsum("vkd,qd->vq", image_emb.astype(np.float64), text_emb.astype(np.float64)) / n_rand
    else:
        b = np.zeros((len(imgs), len(texts)))
    return ITRScores(
        prompts=list(prompts),
        image_ids=[im.image_id for im in imgs],
        b=b,
        embeddings=image_emb.astype(np.float32),
        text_embeddings=text_emb.astype(np.float32),
        model_spec=scorer.spec,
        weights_sha256=scorer.weights_sha256,
        random_weights=scorer.random_weights,
    )


def _vqa(job: ScoreJob, prompts, store, progress, batch_map: BatchMap) -> VQAScores:
    scorer, imgs, n_rand = job.scorer, job.images, job.n_rand
    shift_order = (job.max_shift, job.order)
    model = scorer.cache_identity()
    aug = copy_settings(*shift_order)
    questions = list(dict.fromkeys(p.text for p in prompts))

    def key(i: int, k: int, q: str) -> str:
        return _key("vqa", model, imgs[i].hash, aug, k, q)

    # For each copy, the questions it still lacks; copies lacking the same set are answered together.
    groups: dict[tuple[str, ...], list[tuple[int, int]]] = {}
    total = 0
    have: dict[str, Any] = {}
    for i in range(len(imgs)):
        for k in range(n_rand):
            for q in questions:
                value = _cached(store, key(i, k, q), _is_answer)
                if value is not None:
                    have[key(i, k, q)] = value
            lack = tuple(q for q in questions if key(i, k, q) not in have)
            if lack:
                groups.setdefault(lack, []).append((i, k))
                total += len(lack)
    ticker = _Ticker(progress, total)

    size = copy_batch(scorer, COPY_BATCH)
    batches = (b for lack, copies in groups.items() for b in _copy_batches(copies, lack, size))
    for batch, answers in batch_map(job, batches):
        lack = batch.questions
        with store.transact():
            for (i, k), row in zip(batch.copies, answers, strict=True):
                for q, ans in zip(lack, row, strict=True):
                    have[key(i, k, q)] = (ans.text, ans.parsed, float(ans.p_yes))
                    store.set(key(i, k, q), have[key(i, k, q)])
        ticker.tick(len(batch.copies) * len(lack))

    n_v, n_q = len(imgs), len(prompts)
    s = np.zeros((n_v, n_q))
    valid = np.zeros((n_v, n_q), bool)
    n_valid = np.zeros((n_v, n_q), np.int64)
    p_yes = np.zeros((n_v, n_q))
    texts: list[list[list[str]]] = []
    for i in range(n_v):
        row_texts = []
        for j, p in enumerate(prompts):
            entries = [have[key(i, k, p.text)] for k in range(n_rand)]
            # re-parse the cached answer text: a parser change must not reuse stale parses (the runtime parses afresh)
            states = [implied_state(parse_answer(text), int(p.polarity)) for text, _, _ in entries]
            ok = [st for st in states if st != 0]
            n_valid[i, j] = len(ok)
            valid[i, j] = bool(ok)
            s[i, j] = sum(1 for st in ok if st > 0) / len(ok) if ok else 0.0
            p_yes[i, j] = float(np.mean([py for _, _, py in entries]))
            row_texts.append([t for t, _, _ in entries])
        texts.append(row_texts)
    return VQAScores(
        prompts=list(prompts),
        image_ids=[im.image_id for im in imgs],
        s=s,
        valid=valid,
        p_yes=p_yes,
        n_valid=n_valid,
        answers=texts,
        model_spec=scorer.spec,
        weights_sha256=scorer.weights_sha256,
        random_weights=scorer.random_weights,
    )
