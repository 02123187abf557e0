"""`studio watch --ray`: an offline source's model work on Ray, its decisions and trackers here, in frame order.

The actors run exactly what `studio score --ray` runs (studio.scoring.ray_pool: one model per actor, weights sha256 and
cache identity checked on every worker, frames sent as uint8 bytes with their content hash, which the worker
verifies before making the RGB-shifted copies). The driver then folds their outputs into each recognizer's
decision with the runtime's own code: each model group of the RecognizerSet gets a `_Replay` in place of its
model, which hands back the outputs the cluster computed for the frame, so RecognizerSet.predict (copies,
grouping, the union of questions, the decision rule, calibration, abstention) is the very code the in-process
path runs and the two cannot drift. The driver still makes each frame's copies there (only to check their count:
milliseconds next to a model call), one frame at a time, so it never holds a round's float copies at once.

A live camera or stream is refused: Ray helps when frames can be read ahead and sent out in batches, and a live
feed would only add the cluster's latency to every frame.
"""

from __future__ import annotations

import dataclasses
import itertools
from collections.abc import Iterable, Iterator
from typing import Any

import numpy as np

from studio.imageio import content_hash
from studio.runtime.predict import Prediction, RecognizerSet, as_rgb
from studio.scoring.scores import COPY_BATCH, BatchMap, CopyBatch, ScoreJob, _Image

#: frames read ahead and sent to the actors at once (their batches are COPY_BATCH copies, as `studio score`'s)
ROUND_FRAMES = 16
LIVE_KINDS = ("camera", "stream")


def refuse_live(src: str, kind: str | None = None) -> None:
    """ValueError for a camera index or a URL (open_source's own rule), before a camera is opened or Ray started;
    `kind`: the opened source's, checked again."""
    kind = kind or ("camera" if src.isdigit() else "stream" if "://" in src else None)
    if kind in LIVE_KINDS:
        raise ValueError(
            f"--ray predicts over offline sources (a video file, an image folder, a robot log), and {src} is a "
            f"live {kind}: run `studio watch` without --ray, or record it first and watch the recording"
        )


class _Replay:
    """One model group's stand-in in the driver's RecognizerSet: returns the cluster's outputs for the frame."""

    def __init__(self, scorer: Any, questions: list[str]) -> None:
        self.scorer, self.kind, self.spec, self.questions = scorer, scorer.kind, scorer.spec, questions
        self.preprocess = getattr(scorer, "preprocess", None)  # the resize-first orders resize in the runtime
        self.outputs: list | None = None

    def _take(self, flat: list) -> list:
        out, self.outputs = self.outputs, None
        if out is None or len(out) != len(flat):
            raise RuntimeError(
                f"watch --ray: {len(flat)} copies of a frame, but the cluster's outputs are for "
                f"{'none' if out is None else len(out)}"
            )
        return out

    def embed_images(self, flat: list) -> np.ndarray:
        return np.stack(self._take(flat))

    def encode_images(self, flat: list) -> list:
        return self._take(flat)  # the answer rows themselves: answer() hands them on

    # the resize-first orders: the runtime hands over the copies' model inputs, (n, 3, H, W)
    def embed_inputs(self, inputs: Any) -> np.ndarray:
        return self.embed_images(list(inputs))

    def encode_inputs(self, inputs: Any) -> list:
        return self.encode_images(list(inputs))

    def answer(self, rows: list, questions: list[str]) -> list:
        if list(questions) != self.questions:
            raise RuntimeError(
                f"watch --ray asked the cluster {self.questions}, the runtime asks {questions}"
            )
        return rows


def _replay_set(rset: RecognizerSet) -> tuple[RecognizerSet, list[tuple[_Replay, Any]]]:
    """The set with one _Replay per group (RecognizerSet's own key: model, kind, N_rand, max_shift, order), and each
    group's replay with its first recognizer; VQA questions are the group's union, in the set's order."""
    groups: dict[tuple, list[str]] = {}
    for name, r in rset.recognizers.items():
        groups.setdefault((id(r.scorer), r.kind, r.n_rand, r.max_shift, r.order), []).append(name)
    swapped, out = {}, []
    for names in groups.values():
        union: list[str] = []
        for n in names:
            union += [q for q in rset.recognizers[n].questions if q not in union]
        first = rset.recognizers[names[0]]
        replay = _Replay(first.scorer, union)
        out.append((replay, first))
        swapped.update({n: dataclasses.replace(rset.recognizers[n], scorer=replay) for n in names})
    return RecognizerSet({n: swapped[n] for n in rset.recognizers}), out


def _cluster_outputs(batch_map: BatchMap, replay: _Replay, first: Any, images: list[_Image]) -> list:
    """Every copy's output, image after image, copy after copy, from batches that finish in any order."""
    pairs = [(i, k) for i in range(len(images)) for k in range(first.n_rand)]
    batches = [
        CopyBatch(pairs[s : s + COPY_BATCH], tuple(replay.questions))
        for s in range(0, len(pairs), COPY_BATCH)
    ]
    job = ScoreJob(replay.scorer, images, first.n_rand, first.max_shift, first.order)
    got: dict[tuple[int, int], Any] = {}
    for batch, outputs in batch_map(job, batches):
        got.update(zip(batch.copies, outputs, strict=True))
    return [got[p] for p in pairs]


def predicted(
    frames: Iterable[tuple[float, Any]],
    rset: RecognizerSet,
    batch_map: BatchMap,
    round_frames: int = ROUND_FRAMES,
) -> Iterator[tuple[float, np.ndarray, dict[str, Prediction]]]:
    """(t, frame, name → Prediction) in frame order, as `rset.predict(frame)` gives, the model calls made by
    batch_map (a RayScoring) round by round."""
    replay_set, groups = _replay_set(rset)
    it = iter(frames)
    n = 0
    while chunk := list(itertools.islice(it, round_frames)):
        rgbs = [as_rgb(rgb) for _, rgb in chunk]
        images = [_Image(f"frame {n + j}", rgb, content_hash(rgb)) for j, rgb in enumerate(rgbs)]
        outs = [_cluster_outputs(batch_map, replay, first, images) for replay, first in groups]
        for j, ((t, _), rgb) in enumerate(zip(chunk, rgbs, strict=True)):
            for (replay, first), o in zip(groups, outs, strict=True):
                replay.outputs = o[j * first.n_rand : (j + 1) * first.n_rand]
            yield t, rgb, replay_set.predict(rgb)
        n += len(chunk)
