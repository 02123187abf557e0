"""Frozen recognizers of the reduce-resize-then-shift order (new projects' order), ITR (tiny:itr) and VQA (tiny:vqa),
with their predictions on frames big enough to be halved: any change to the halvings, the bilinear rest, the crop,
the small image's seeding or the normalisation fails here. The resize-then-shift goldens (tests/test_golden_v3.py)
and the shift-then-resize ones keep their orders and predict as before.

The frames are VGA and camera sizes from integer arithmetic only (no RNG, no files): tiny:itr's 32×42 from 480×640
is three halvings then bilinear; an odd frame takes no halving and the area path; a 1080p frame stops halving at an
odd side. Random weights: a fingerprint, not accuracies. Regenerate only for an intended change:
`.venv/bin/python tests/test_golden_reduce.py --write`, and say why in the commit.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from tests import test_golden as itr_golden
from tests import test_golden_v3 as v3

GOLDEN = Path(__file__).resolve().parent / "golden"
FILES = {
    "itr": (GOLDEN / "tiny-itr-door-reduce.json", GOLDEN / "tiny-itr-door-reduce.expected.json"),
    "vqa": (GOLDEN / "tiny-vqa-door-reduce.json", GOLDEN / "tiny-vqa-door-reduce.expected.json"),
}
SIZES = [(480, 640), (240, 320), (481, 641), (1080, 1920), (96, 128), (720, 1280)]


def frames() -> dict[str, np.ndarray]:
    """Camera-sized frames from integer arithmetic: gradients, a fine checker that the halvings average, and a
    saturated band where the RGBShift clip matters."""
    out = {}
    for i, (h, w) in enumerate(SIZES):
        y, x = np.mgrid[0:h, 0:w].astype(np.int64)
        r = (x * (37 + 11 * i) // w + y * 5 * (i + 1) // 4) % 256
        g = (y * (200 - 20 * i) // h + ((x // (i + 1)) % 2) * 60) % 256
        b = ((x + 2 * y) * (3 + i) // 7 + 40 * i) % 256
        img = np.stack([r, g, b], axis=-1).astype(np.uint8)
        img[: h // 6] = 255
        out[f"frame-{h}x{w}"] = img
    return out


def _doc(kind: str, scorer) -> dict:
    """The schema-2 goldens' prompts, weights, calibration and band, in the reduce-resize-then-shift order."""
    return v3._doc(kind, scorer, "reduce-resize-then-shift", name=f"tiny-{kind}-door-reduce")


def _predictions(_kind: str, recognizer) -> list[dict]:
    return itr_golden.predictions(recognizer, frames())


@pytest.fixture(scope="module")
def scorers():
    from studio.models import create_scorer

    return {"itr": create_scorer("tiny:itr", device="cpu"), "vqa": create_scorer("tiny:vqa", device="cpu")}


def test_the_golden_frames_are_halved_for_both_models(scorers):
    """The fingerprint covers what the order adds: most frames are halved for each model's input."""
    from studio.models.preprocess import halvings

    for kind, sc in scorers.items():
        pre = sc.preprocess
        counts = []
        for h, w in SIZES:
            if pre.resize_mode == "shortest":
                t = pre.short_side or min(pre.height, pre.width)
                size = (t, int(t * w / h)) if h <= w else (int(t * h / w), t)
            else:
                size = (pre.height, pre.width)
            counts.append(halvings(h, w, *size))
        assert sum(c > 0 for c in counts) >= 4 and 0 in counts, (kind, counts)


@pytest.mark.parametrize("kind", ["itr", "vqa"])
def test_reduce_order_golden_predicts_what_it_predicted(kind, scorers):
    from studio.augment import REDUCE_FIRST
    from studio.runtime import Recognizer

    path, expected_path = FILES[kind]
    r = Recognizer.load(path, scorer=scorers[kind])
    assert r.order == REDUCE_FIRST
    v3.assert_predicts_as_recorded(_predictions(kind, r), expected_path)


@pytest.mark.parametrize("kind", ["itr", "vqa"])
def test_reduce_order_golden_is_what_build_makes_today(kind, scorers):
    v3.assert_rebuilt_as_committed(kind, FILES[kind][0], _doc(kind, scorers[kind]))


def test_the_orders_differ_on_the_same_frames(scorers):
    """The reduce golden and the resize-then-shift one share prompts and weights: only the order differs."""
    from studio.runtime import Recognizer

    shown = list(frames().values())
    reduced = Recognizer.load(FILES["itr"][0], scorer=scorers["itr"]).scores(shown)
    resized = Recognizer.load(v3.FILES["itr"][0], scorer=scorers["itr"]).scores(shown)
    assert max(abs(a - b) for a, b in zip(reduced, resized, strict=True)) > 1e-4


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit("usage: python tests/test_golden_reduce.py --write   (regenerates the reduce-order goldens)")
    v3.write(FILES, _doc, _predictions)
