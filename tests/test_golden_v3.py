"""Frozen schema-3 recognizers of the resize-then-shift order, ITR (tiny:itr) and VQA (tiny:vqa), with their
predictions on the generated golden frames: any change to OpenCV's pinned resize, the small image's seeding, the
channel-first shift, the normalisation or the one batched forward fails here. The schema-1 and schema-2 goldens
(tests/test_golden.py, tests/test_golden_vqa.py) keep the shift-then-resize order and predict as before.

Random weights: a fingerprint, not accuracies. Regenerate only for an intended change:
`.venv/bin/python tests/test_golden_v3.py --write`, and say why in the commit.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from tests import test_golden as itr_golden
from tests import test_golden_vqa as vqa_golden

GOLDEN = Path(__file__).resolve().parent / "golden"
FILES = {
    "itr": (GOLDEN / "tiny-itr-door-v3.json", GOLDEN / "tiny-itr-door-v3.expected.json"),
    "vqa": (GOLDEN / "tiny-vqa-door-v3.json", GOLDEN / "tiny-vqa-door-v3.expected.json"),
}


def _doc(kind: str, scorer, order: str = "resize-then-shift", name: str | None = None) -> dict:
    """The schema-2 golden's prompts, weights, calibration and band, in a resize-first order (this file's:
    resize-then-shift; tests/test_golden_reduce.py's: reduce-resize-then-shift)."""
    from studio import recognizer as rec

    if kind == "itr":
        weights = [p["weight"] for p in json.loads(itr_golden.RECOGNIZER_V2.read_text())["prompts"]]
        doc = itr_golden.build_doc(scorer, weights, v2=True)
    else:
        doc = vqa_golden._doc(scorer, v2=True)
    doc["preprocess"] = scorer.preprocess_contract(order)
    if name is not None:
        doc["name"] = name
    rec.validate(doc)
    return doc


def assert_predicts_as_recorded(got: list[dict], expected_path: Path) -> None:
    """Same images, verdicts and unsure marks; score and p within the file's rounding."""
    expected = json.loads(expected_path.read_text())["predictions"]
    assert [g["image"] for g in got] == [e["image"] for e in expected]
    for g, e in zip(got, expected, strict=True):
        assert (g["label"], g["state"], g["unsure"]) == (e["label"], e["state"], e["unsure"]), g["image"]
        assert g["score"] == pytest.approx(e["score"], rel=1e-4, abs=1e-6), g["image"]
        assert g["p"] == pytest.approx(e["p"], abs=1e-4)


def assert_rebuilt_as_committed(kind: str, committed_path: Path, rebuilt: dict) -> None:
    """The committed file (migrated to today's schema) equals what the builder makes today, direction to 1e-6."""
    from studio import recognizer as rec

    committed = rec.migrate(json.loads(committed_path.read_text()))
    if kind == "itr":
        import numpy as np

        d = rec.decode_direction(committed.pop("direction"))
        np.testing.assert_allclose(rec.decode_direction(rebuilt.pop("direction")), d, rtol=0, atol=1e-6)
    committed.pop("studio_version")
    rebuilt.pop("studio_version")
    assert rebuilt == committed


def _predictions(kind: str, recognizer) -> list[dict]:
    return (itr_golden if kind == "itr" else vqa_golden).predictions(recognizer)


def _frames(kind: str):
    return (itr_golden.images if kind == "itr" else vqa_golden.frames)()


@pytest.fixture(scope="module")
def scorers():
    from studio.models import create_scorer

    return {"itr": create_scorer("tiny:itr", device="cpu"), "vqa": create_scorer("tiny:vqa", device="cpu")}


@pytest.mark.parametrize("kind", ["itr", "vqa"])
def test_schema3_golden_predicts_what_it_predicted(kind, scorers):
    from studio.runtime import Recognizer

    path, expected_path = FILES[kind]
    from studio import recognizer as rec

    r = Recognizer.load(path, scorer=scorers[kind])
    assert json.loads(path.read_text())["schema_version"] == 3  # the committed file stays a schema-3 one
    assert r.doc["schema_version"] == rec.SCHEMA_VERSION and r.order == "resize-then-shift"
    assert_predicts_as_recorded(_predictions(kind, r), expected_path)


@pytest.mark.parametrize("kind", ["itr", "vqa"])
def test_schema3_golden_is_what_build_makes_today(kind, scorers):

    # schema 3 → today's on migration: no bound recorded
    assert_rebuilt_as_committed(kind, FILES[kind][0], _doc(kind, scorers[kind]))


def test_schema3_orders_differ_on_the_same_frames(scorers):
    """The v3 ITR file and the v2 one share prompts and weights: only the order differs, and it shows."""
    from studio.runtime import Recognizer

    v3 = Recognizer.load(FILES["itr"][0], scorer=scorers["itr"]).scores(list(_frames("itr").values()))
    v2 = Recognizer.load(itr_golden.RECOGNIZER_V2, scorer=scorers["itr"]).scores(
        list(_frames("itr").values())
    )
    assert max(abs(a - b) for a, b in zip(v3, v2, strict=True)) > 1e-4


def write(files: dict, make_doc, predictions) -> None:
    """Save each kind's recognizer (make_doc(kind, scorer)) and what it predicts (predictions(kind, recognizer))."""
    from studio import recognizer as rec
    from studio.atomic import write_text_atomic
    from studio.models import create_scorer
    from studio.runtime import Recognizer

    for kind, spec in (("itr", "tiny:itr"), ("vqa", "tiny:vqa")):
        sc = create_scorer(spec, device="cpu")
        path, expected = files[kind]
        rec.save(make_doc(kind, sc), path)
        preds = predictions(kind, Recognizer.load(path, scorer=sc))
        note = f"{spec} has random weights: these are a fingerprint of the pipeline, not accuracies"
        write_text_atomic(expected, json.dumps({"note": note, "predictions": preds}, indent=2) + "\n")
        for p in preds:
            print(f"{kind}\t{p['image']}\t{p['state']}\t{p['label']:+d}\t{p['score']:.6f}\tp={p['p']:.3f}")


if __name__ == "__main__":
    if "--write" not in sys.argv:
        sys.exit("usage: python tests/test_golden_v3.py --write   (regenerates the schema-3 goldens)")
    write(FILES, _doc, _predictions)
