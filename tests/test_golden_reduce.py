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

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from tests import test_golden as itr_golden
from tests import test_golden_vqa as vqa_golden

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
    from studio import recognizer as rec
    from studio.augment import REDUCE_FIRST

    if kind == "itr":
        weights = [p["weight"] for p in json.loads(itr_golden.RECOGNIZER_V2.read_text())["prompts"]]
        doc = itr_golden.build_doc(scorer, weights, v2=True)
    else:
        doc = vqa_golden._doc(scorer, v2=True)
    doc["preprocess"] = scorer.preprocess_contract(REDUCE_FIRST)
    doc["name"] = f"tiny-{kind}-door-reduce"
    rec.validate(doc)
    return doc


def _predictions(recognizer) -> list[dict]:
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
    got = _predictions(r)
    expected = json.loads(expected_path.read_text())["predictions"]
    assert [g["image"] for g in got] == [e["image"] for e in expected]
    for g, e in zip(got, expected, strict=True):
        assert (g["label"], g["state"], g["unsure"]) == (e["label"], e["state"], e["unsure"]), g["image"]
        assert g["score"] == pytest.approx(e["score"], rel=1e-4, abs=1e-6), g["image"]
        assert g["p"] == pytest.approx(e["p"], abs=1e-4)


@pytest.mark.parametrize("kind", ["itr", "vqa"])
def test_reduce_order_golden_is_what_build_makes_today(kind, scorers):
    from studio import recognizer as rec

    committed = rec.migrate(json.loads(FILES[kind][0].read_text()))
    rebuilt = _doc(kind, scorers[kind])
    if kind == "itr":
        d = rec.decode_direction(committed.pop("direction"))
        np.testing.assert_allclose(rec.decode_direction(rebuilt.pop("direction")), d, rtol=0, atol=1e-6)
    committed.pop("studio_version")
    rebuilt.pop("studio_version")
    assert rebuilt == committed


def test_the_orders_differ_on_the_same_frames(scorers):
    """The reduce golden and the resize-then-shift one share prompts and weights: only the order differs."""
    from studio.runtime import Recognizer
    from tests import test_golden_v3 as v3

    shown = list(frames().values())
    reduced = Recognizer.load(FILES["itr"][0], scorer=scorers["itr"]).scores(shown)
    resized = Recognizer.load(v3.FILES["itr"][0], scorer=scorers["itr"]).scores(shown)
    assert max(abs(a - b) for a, b in zip(reduced, resized, strict=True)) > 1e-4


def _write() -> None:
    from studio import recognizer as rec
    from studio.atomic import write_text_atomic
    from studio.models import create_scorer
    from studio.runtime import Recognizer

    for kind, spec in (("itr", "tiny:itr"), ("vqa", "tiny:vqa")):
        sc = create_scorer(spec, device="cpu")
        path, expected = FILES[kind]
        rec.save(_doc(kind, sc), path)
        preds = _predictions(Recognizer.load(path, scorer=sc))
        note = f"{spec} has random weights: these are a fingerprint of the pipeline, not accuracies"
        write_text_atomic(expected, json.dumps({"note": note, "predictions": preds}, indent=2) + "\n")
        for p in preds:
            print(f"{kind}\t{p['image']}\t{p['state']}\t{p['label']:+d}\t{p['score']:.6f}\tp={p['p']:.3f}")


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit("usage: python tests/test_golden_reduce.py --write   (regenerates the reduce-order goldens)")
    _write()
