"""studio.runtime on real tiny models (random weights: only the arithmetic and the wiring are tested, never accuracy).

The runtime must give the scores that tuning's pipeline gives (copies by studio.augment, embeddings by the scorer),
refuse what it cannot trust (other weights, other preprocessing, another kind of model, bad images) and share the
image encoder between the recognizers of one model.
"""

from __future__ import annotations

import copy
import json

import numpy as np
import pytest

from studio import recognizer as rec
from studio import runtime
from studio.augment import rgb_shift_copies
from studio.imageio import encode_png
from studio.prompts import expand
from studio.tuning import freeze

ITR_TEMPLATE = "{, the photo of} {, a, the, this, that} [open, closed] door"
VQA_TEMPLATE = "Is {the, this} door [open, closed] ?"


def frames(n: int = 4, h: int = 30, w: int = 44, seed: int = 0) -> list[np.ndarray]:
    """Deterministic synthetic frames (gradients + noise), different content each."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w]
    out = []
    for i in range(n):
        base = np.stack([x / w, y / h, ((x * (i + 1) + y) % w) / w], axis=-1) * 255
        out.append(np.clip(base + rng.normal(0, 25, (h, w, 3)), 0, 255).astype(np.uint8))
    return out


@pytest.fixture(scope="module")
def itr_scorer():
    from studio.models import create_scorer

    return create_scorer("tiny:itr", device="cpu")


@pytest.fixture(scope="module")
def vqa_scorer():
    from studio.models import create_scorer

    return create_scorer("tiny:vqa", device="cpu")


def itr_doc(scorer, seed: int = 0, n_rand: int = 5) -> dict:
    prompts = expand([ITR_TEMPLATE])
    w = np.random.default_rng(seed).uniform(0, 1, len(prompts))
    return freeze.build(
        kind="itr",
        prompts=prompts,
        weights=w,
        states=("open", "closed"),
        spec=scorer.spec,
        weights_sha256=scorer.weights_sha256,
        preprocess=scorer.preprocess_contract(),
        card=freeze.model_card(spec=scorer.spec, setting="opt", project="door"),
        text_embeddings=scorer.embed_texts([p.text for p in prompts]),
        n_rand=n_rand,
    )


def vqa_doc(scorer) -> dict:
    prompts = expand([VQA_TEMPLATE])
    return freeze.build(
        kind="vqa",
        prompts=prompts,
        weights=[1.0, 0.5, 0.25, 1.0],
        states=("open", "closed"),
        spec=scorer.spec,
        weights_sha256=scorer.weights_sha256,
        preprocess=scorer.preprocess_contract(),
        card=freeze.model_card(spec=scorer.spec, setting="opt", project="door"),
        n_rand=3,
    )


class VisionCounter:
    """Counts images through the real vision tower (a forward pre-hook on the torch module)."""

    def __init__(self, module):
        self.images = 0
        self.handle = module.register_forward_pre_hook(self._count, with_kwargs=True)

    def _count(self, _module, args, kwargs):
        x = args[0] if args else kwargs["pixel_values"]
        self.images += int(x.shape[0])

    def close(self):
        self.handle.remove()


# --- copies ------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("shape", "n_rand", "shift"), [((30, 44), 5, 0.1), ((7, 3), 1, 0.0), ((64, 48), 8, 0.5)]
)
def test_runtime_copies_are_bit_identical_to_augment(shape, n_rand, shift):
    img = frames(1, *shape, seed=n_rand)[0]
    img[0, 0] = [0, 255, 3]  # saturated pixels, where the clip matters
    mine = runtime.copies_for([img], n_rand, shift)[0]
    ref = rgb_shift_copies(img, n_rand=n_rand, max_shift=shift)
    assert len(mine) == n_rand
    for a, b in zip(mine, ref, strict=True):
        assert a.dtype == np.float32 and a.shape == b.shape and a.flags.c_contiguous
        assert np.array_equal(a, b)


# --- ITR ---------------------------------------------------------------------------------------------------------


def test_itr_prediction_is_the_mean_over_copies_of_v_dot_d(itr_scorer, tmp_path):
    doc = itr_doc(itr_scorer)
    path = rec.save(doc, tmp_path / "door.json")
    r = runtime.Recognizer.load(path, scorer=itr_scorer)
    d = rec.decode_direction(doc["direction"])
    for img in frames(3):
        emb = itr_scorer.embed_images(rgb_shift_copies(img, n_rand=5, max_shift=0.1))
        expected = float(np.mean(emb @ d))
        p = r.predict(img)
        assert p.score == pytest.approx(expected, abs=1e-6)
        assert p.margin == pytest.approx(p.score - 0.0)
        assert p.label == (1 if p.score > 0 else -1)
        assert p.state == ("open" if p.label == 1 else "closed")


def test_predict_batch_equals_predict_one_by_one(itr_scorer):
    r = runtime.Recognizer.from_document(itr_doc(itr_scorer), scorer=itr_scorer)
    imgs = frames(4)
    batch = r.predict_batch(imgs)
    singles = [r.predict(im) for im in imgs]
    for a, b in zip(batch, singles, strict=True):
        assert a.label == b.label and a.state == b.state
        assert a.score == pytest.approx(b.score, abs=1e-6)


def test_same_picture_same_score_whatever_file_it_came_from(itr_scorer, tmp_path):
    """Seeding by content hash: a PNG of the frame scores exactly as the array does."""
    r = runtime.Recognizer.from_document(itr_doc(itr_scorer), scorer=itr_scorer)
    img = frames(1)[0]
    f = tmp_path / "frame.png"
    f.write_bytes(encode_png(img))
    assert r.predict(str(f)).score == r.predict(img).score


def test_vision_forwards_do_not_depend_on_the_number_of_prompts(itr_scorer):
    counter = VisionCounter(itr_scorer.model.visual)
    try:
        for n_rand in (5, 2):
            doc = itr_doc(itr_scorer, n_rand=n_rand)
            r = runtime.Recognizer.from_document(doc, scorer=itr_scorer)
            counter.images = 0
            r.predict_batch(frames(3))
            assert counter.images == 3 * n_rand
    finally:
        counter.close()


# --- refusals ----------------------------------------------------------------------------------------------------


def test_weights_with_another_checksum_are_refused_unless_allowed(itr_scorer, tmp_path):
    doc = itr_doc(itr_scorer)
    doc["model"]["weights_sha256"] = "0" * 64
    path = rec.save(doc, tmp_path / "door.json")
    with pytest.raises(
        rec.RecognizerError, match=r"door.json: the weights of model 'tiny:itr' here have sha256"
    ):
        runtime.Recognizer.load(path, scorer=itr_scorer)
    r = runtime.Recognizer.load(path, scorer=itr_scorer, allow_weights_mismatch=True)
    img = frames(1)[0]
    copies = rgb_shift_copies(img, n_rand=r.n_rand, max_shift=r.max_shift)  # tuning's path, not the runtime's
    want = float(
        np.mean(np.asarray(itr_scorer.embed_images(copies)) @ rec.decode_direction(doc["direction"]))
    )
    pred = r.predict(img)
    assert pred.score == pytest.approx(want, abs=1e-5)
    assert pred.label == (1 if want > r.threshold else -1)


def test_other_preprocessing_is_refused(itr_scorer):
    doc = itr_doc(itr_scorer)
    doc["preprocess"]["height"] = 64
    with pytest.raises(rec.RecognizerError, match=r"preprocesses images differently .* keys height"):
        runtime.Recognizer.from_document(doc, scorer=itr_scorer)


def test_a_recognizer_of_another_kind_is_refused(itr_scorer, vqa_scorer):
    with pytest.raises(rec.RecognizerError, match="the recognizer is vqa but model 'tiny:itr' is itr"):
        runtime.Recognizer.from_document(vqa_doc(vqa_scorer), scorer=itr_scorer)


def test_direction_of_another_dimension_is_refused_at_prediction(itr_scorer):
    doc = itr_doc(itr_scorer)
    doc["direction"] = rec.encode_direction(np.ones(8, np.float32))
    r = runtime.Recognizer.from_document(doc, scorer=itr_scorer)
    with pytest.raises(
        rec.RecognizerError, match="'direction.dim' is 8 but model 'tiny:itr' embeds images into 16"
    ):
        r.predict(frames(1)[0])


def test_load_refuses_a_broken_file_naming_the_field(itr_scorer, tmp_path):
    doc = itr_doc(itr_scorer)
    del doc["augmentation"]["n_rand"]
    path = tmp_path / "door.json"
    path.write_text(json.dumps(doc))
    with pytest.raises(rec.RecognizerError, match=r"door.json: field 'augmentation.n_rand' is missing"):
        runtime.Recognizer.load(path, scorer=itr_scorer)


@pytest.mark.parametrize(
    ("image", "message"),
    [
        (np.zeros((8, 8, 3), np.float32), "expected uint8 RGB pixels"),
        (np.zeros((8, 8), np.uint8), r"H×W×3 RGB image, got an array of shape \(8, 8\)"),
        (np.zeros((8, 8, 4), np.uint8), r"shape \(8, 8, 4\)"),
    ],
)
def test_bad_images_get_a_clear_error(itr_scorer, image, message):
    r = runtime.Recognizer.from_document(itr_doc(itr_scorer), scorer=itr_scorer)
    with pytest.raises(ValueError, match=message):
        r.predict(image)


# --- VQA ---------------------------------------------------------------------------------------------------------


def test_vqa_prediction_is_the_weighted_share_of_answers_implying_positive(vqa_scorer):
    doc = vqa_doc(vqa_scorer)
    r = runtime.Recognizer.from_document(doc, scorer=vqa_scorer)
    prompts = doc["prompts"]
    w = np.array([p["weight"] for p in prompts])
    for img in frames(2, seed=3):
        copies = rgb_shift_copies(img, n_rand=3, max_shift=0.1)
        answers = vqa_scorer.answer(vqa_scorer.encode_images(copies), [p["text"] for p in prompts])
        y = []
        for i, p in enumerate(prompts):
            states = [{"yes": p["polarity"], "no": -p["polarity"]}.get(row[i].parsed, 0) for row in answers]
            ok = [s for s in states if s != 0]
            y.append(sum(s > 0 for s in ok) / len(ok) if ok else 0.0)
        expected = float(np.dot(w, y) / w.sum())
        pred = r.predict(img)
        assert pred.score == pytest.approx(expected, abs=1e-12)
        assert pred.label == (1 if expected > 0.5 else -1) and pred.margin == pytest.approx(expected - 0.5)


# --- sets --------------------------------------------------------------------------------------------------------


def test_recognizer_set_runs_each_model_once_and_agrees_with_single_recognizers(itr_scorer, vqa_scorer):
    docs = {
        "door": itr_doc(itr_scorer, seed=1),
        "fridge": itr_doc(itr_scorer, seed=2),
        "light": vqa_doc(vqa_scorer),
    }
    singles = {
        name: runtime.Recognizer.from_document(d, scorer=vqa_scorer if d["kind"] == "vqa" else itr_scorer)
        for name, d in docs.items()
    }
    rs = runtime.RecognizerSet(singles)
    imgs = frames(3, seed=7)
    itr_count = VisionCounter(itr_scorer.model.visual)
    vqa_count = VisionCounter(vqa_scorer.model.vision_model)
    try:
        together = rs.predict_batch(imgs)
        assert itr_count.images == 3 * 5  # not 2 × 3 × 5: both ITR recognizers share the encoder pass
        assert vqa_count.images == 3 * 3
    finally:
        itr_count.close()
        vqa_count.close()
    assert [list(t) for t in together] == [["door", "fridge", "light"]] * 3
    for name, r in singles.items():
        alone = r.predict_batch(imgs)
        for j in range(3):
            assert together[j][name].label == alone[j].label
            assert together[j][name].score == pytest.approx(alone[j].score, abs=1e-6)


def test_recognizer_set_loads_files_sharing_one_scorer_per_model(itr_scorer, tmp_path):
    a = rec.save(itr_doc(itr_scorer, seed=1), tmp_path / "door.json")
    b = rec.save(itr_doc(itr_scorer, seed=2), tmp_path / "cabinet.json")
    rs = runtime.RecognizerSet.load([a, b], device="cpu")
    assert list(rs.recognizers) == ["door", "cabinet"]
    assert rs.recognizers["door"].scorer is rs.recognizers["cabinet"].scorer
    img = frames(1)[0]
    out = rs.predict(img)
    assert set(out) == {"door", "cabinet"}
    emb = np.asarray(itr_scorer.embed_images(rgb_shift_copies(img, n_rand=5)))
    for name, seed in (("door", 1), ("cabinet", 2)):
        want = float(np.mean(emb @ rec.decode_direction(itr_doc(itr_scorer, seed=seed)["direction"])))
        assert out[name].score == pytest.approx(want, abs=1e-5)
        assert out[name].label == (1 if want > 0 else -1)


def test_recognizer_set_refuses_two_files_with_one_name(itr_scorer, tmp_path):
    doc = itr_doc(itr_scorer)
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = rec.save(doc, tmp_path / "a" / "door.json")
    b = rec.save(copy.deepcopy(doc), tmp_path / "b" / "door.json")
    with pytest.raises(ValueError, match="both named 'door'"):
        runtime.RecognizerSet.load([a, b])


def test_recognizers_of_one_model_loaded_one_by_one_share_the_model(itr_scorer, tmp_path):
    a = rec.save(itr_doc(itr_scorer, seed=1), tmp_path / "door.json")
    b = rec.save(itr_doc(itr_scorer, seed=2), tmp_path / "fridge.json")
    ra, rb = runtime.Recognizer.load(a, device="cpu"), runtime.Recognizer.load(b, device="cpu")
    assert ra.scorer is rb.scorer
    assert ra.predict(frames(1)[0]).score != rb.predict(frames(1)[0]).score
