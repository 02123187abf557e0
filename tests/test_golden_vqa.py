"""A committed schema-1 tiny:vqa recognizer and its predictions on generated frames, frozen before the schema-2
decision rule existed: a schema-1 file must keep predicting exactly what it predicted, whatever later studios do.

The frames were chosen because the real tiny:vqa model answers them awkwardly: one has no valid answer at all
(flat-0), several have questions with no valid answer among the copies (the old rule counts those as a vote for
the negative state), and several land exactly on the 0.5 threshold (shares are multiples of 1/N_rand, N_rand = 4),
which the old rule sends to −1. tiny:vqa has random weights: the predictions are a fingerprint, not accuracies.
Regenerate only for an intended change: `.venv/bin/python tests/test_golden_vqa.py --write`, and say why.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from tests.test_golden import predictions as golden_predictions

GOLDEN = Path(__file__).resolve().parent / "golden"
RECOGNIZER = GOLDEN / "tiny-vqa-door.json"
EXPECTED = GOLDEN / "tiny-vqa-door.expected.json"
#: the same questions and frames as a schema-2 file: the v2 rule, a planted calibration and band
RECOGNIZER_V2 = GOLDEN / "tiny-vqa-door-v2.json"
EXPECTED_V2 = GOLDEN / "tiny-vqa-door-v2.expected.json"
SLOPE_V2, HALF_WIDTH_V2 = 2.5, 0.1
TEMPLATE = "Is {the, this, that} door [open, closed]?"
CREATED = "2025-01-01T00:00:00Z"
N_RAND = 4
#: frames of the generated family (see frames()) that show invalid answers and exact ties, and one flat black
CHOSEN = (0, 1, 2, 4, 5, 7, 9, 10, 11)


def frames() -> dict[str, np.ndarray]:
    """Synthetic frames from integer arithmetic only (no RNG, no files): the same bytes on every machine."""
    out = {}
    for i in CHOSEN:
        h, w = 24 + (i * 7) % 29, 24 + (i * 11) % 31
        y, x = np.mgrid[0:h, 0:w].astype(np.int64)
        r = (x * (29 + 13 * i) // w + y * 3 * (i + 2)) % 256
        g = (y * (180 + 17 * i) // h + (x * y) % (13 + i)) % 256
        b = ((2 * x + y) * (5 + i) + 31 * i) % 256
        out[f"frame-{i}"] = np.stack([r, g, b], axis=-1).astype(np.uint8)
    out["flat-0"] = np.zeros((20, 20, 3), np.uint8)  # tiny:vqa gives no valid answer to any question here
    return out


def predictions(recognizer) -> list[dict]:
    return golden_predictions(recognizer, frames())


@pytest.fixture(scope="module")
def scorer():
    from studio.models import create_scorer

    return create_scorer("tiny:vqa", device="cpu")


def test_schema1_vqa_golden_predicts_what_it_predicted(scorer):
    from studio.runtime import Recognizer

    assert json.loads(RECOGNIZER.read_text())["schema_version"] == 1
    r = Recognizer.load(RECOGNIZER, scorer=scorer)
    expected = json.loads(EXPECTED.read_text())["predictions"]
    got = predictions(r)
    assert [g["image"] for g in got] == [e["image"] for e in expected]
    for g, e in zip(got, expected, strict=True):
        assert (g["label"], g["state"]) == (e["label"], e["state"]), g["image"]
        assert g["score"] == pytest.approx(e["score"], rel=1e-9, abs=1e-12), g["image"]
        assert g["margin"] == pytest.approx(e["margin"], rel=1e-9, abs=1e-12), g["image"]
    # what the golden was chosen for: an image with no valid answer, exact ties sent to −1, and both labels
    by = {e["image"]: e for e in expected}
    assert by["flat-0"]["score"] == 0.0 and by["flat-0"]["label"] == -1
    assert sum(e["score"] == 0.5 and e["label"] == -1 for e in expected) >= 2
    assert {e["label"] for e in expected} == {1, -1}


def test_schema1_vqa_golden_migrates_without_p_and_never_unsure(scorer):
    from studio import recognizer as rec
    from studio.runtime import Recognizer

    doc = rec.load_document(RECOGNIZER)
    assert doc["schema_version"] == rec.SCHEMA_VERSION and doc["decision"]["rule"] == "vqa-weighted-yes-share"
    assert doc["preprocess"]["order"] == "shift-then-resize"
    assert doc["calibration"] is None and doc["abstain"] is None
    preds = Recognizer.load(RECOGNIZER, scorer=scorer).predict_batch(list(frames().values()))
    assert all(p.p is None and not p.unsure and p.state in ("open", "closed") for p in preds)


def test_schema2_vqa_golden_predicts_what_it_predicted(scorer):
    from studio.runtime import Recognizer

    assert json.loads(RECOGNIZER_V2.read_text())["schema_version"] == 2
    got = predictions(Recognizer.load(RECOGNIZER_V2, scorer=scorer))
    expected = json.loads(EXPECTED_V2.read_text())["predictions"]
    assert [g["image"] for g in got] == [e["image"] for e in expected]
    for g, e in zip(got, expected, strict=True):
        assert (g["label"], g["state"], g["unsure"]) == (e["label"], e["state"], e["unsure"]), g["image"]
        assert g["score"] == pytest.approx(e["score"], rel=1e-9, abs=1e-12), g["image"]
        assert g["p"] == pytest.approx(e["p"], rel=1e-9, abs=1e-12), g["image"]
    by = {e["image"]: e for e in expected}
    old = {e["image"]: e for e in json.loads(EXPECTED.read_text())["predictions"]}
    # the new rule on the same answers: no valid answer at all is a tie, and a tie is unsure
    assert by["flat-0"]["score"] == 0.5 and by["flat-0"]["unsure"] and by["flat-0"]["state"] == "unsure"
    assert by["frame-5"]["unsure"] and old["frame-5"]["label"] == -1  # an exact tie, −1 before
    # an invalid question no longer votes −1: frames the old rule called closed now lean open
    assert [i for i in by if by[i]["margin"] > 0 and old[i]["label"] == -1] == ["frame-7", "frame-11"]
    assert by["frame-11"]["state"] == "open"
    # frame-7 (share 0.6) and frame-4 lean open but their p lies inside the band: unsure, label 0
    assert (
        by["frame-7"]["unsure"]
        and by["frame-4"]["unsure"]
        and 0.5 < by["frame-7"]["p"] <= 0.5 + HALF_WIDTH_V2
    )


def _doc(sc, *, v2: bool) -> dict:
    from studio import decision as dec
    from studio.prompts import expand
    from studio.tuning import freeze

    prompts = expand([TEMPLATE])
    return freeze.build(
        kind="vqa",
        prompts=prompts,
        weights=[1.0] * len(prompts),
        states=("open", "closed"),
        spec="tiny:vqa",
        weights_sha256=sc.weights_sha256,
        preprocess=sc.preprocess_contract(),
        card=freeze.model_card(spec="tiny:vqa", setting="opt", project="golden-door", seed=0, engine="fast"),
        n_rand=N_RAND,
        created=CREATED,
        calibration=dec.Calibration(SLOPE_V2, n=20) if v2 else None,
        abstain=dec.Abstain(HALF_WIDTH_V2, met=True, error=0.0, coverage=0.8, n=20) if v2 else None,
    )


def test_schema2_vqa_golden_is_what_build_makes_today(scorer):
    from studio import recognizer as rec

    committed = rec.migrate(json.loads(RECOGNIZER_V2.read_text()))  # schema 2 → today's, order shift-first
    rebuilt = _doc(scorer, v2=True)
    committed.pop("studio_version")
    rebuilt.pop("studio_version")
    assert rebuilt == committed


def _write_v2() -> None:
    from studio import recognizer as rec
    from studio.atomic import write_text_atomic
    from studio.models import create_scorer
    from studio.runtime import Recognizer

    sc = create_scorer("tiny:vqa", device="cpu")
    rec.save(_doc(sc, v2=True), RECOGNIZER_V2)
    preds = predictions(Recognizer.load(RECOGNIZER_V2, scorer=sc))
    note = "tiny:vqa has random weights: these are a fingerprint of the pipeline, not accuracies"
    write_text_atomic(EXPECTED_V2, json.dumps({"note": note, "predictions": preds}, indent=2) + "\n")
    for p in preds:
        print(f"{p['image']}\t{p['state']}\t{p['label']:+d}\t{p['score']:.6f}\tp={p['p']:.3f}")


def _write() -> None:
    from studio import recognizer as rec
    from studio.atomic import write_text_atomic
    from studio.models import create_scorer
    from studio.prompts import expand
    from studio.runtime import Recognizer
    from studio.tuning import freeze

    sc = create_scorer("tiny:vqa", device="cpu")
    prompts = expand([TEMPLATE])
    doc = freeze.build(
        kind="vqa",
        prompts=prompts,
        weights=[1.0] * len(prompts),
        states=("open", "closed"),
        spec="tiny:vqa",
        weights_sha256=sc.weights_sha256,
        preprocess=sc.preprocess_contract(),
        card=freeze.model_card(spec="tiny:vqa", setting="opt", project="golden-door", seed=0, engine="fast"),
        n_rand=N_RAND,
        created=CREATED,
    )
    rec.save(doc, RECOGNIZER)
    preds = predictions(Recognizer.load(RECOGNIZER, scorer=sc))
    note = "tiny:vqa has random weights: these are a fingerprint of the pipeline, not accuracies"
    write_text_atomic(EXPECTED, json.dumps({"note": note, "predictions": preds}, indent=2) + "\n")
    for p in preds:
        print(f"{p['image']}\t{p['state']}\t{p['label']:+d}\t{p['score']:.6f}")


if __name__ == "__main__":
    if (
        "--write-v2" in sys.argv
    ):  # the schema-1 golden stays frozen: --write only for an intended change to it
        _write_v2()
    elif "--write" in sys.argv:
        _write()
    else:
        sys.exit("usage: python tests/test_golden_vqa.py --write-v2 | --write   (regenerates a VQA golden)")
