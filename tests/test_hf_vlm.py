"""hf-vlm: SmolVLM (Idefics3) and Qwen2-VL chat models as yes/no VQA, on tiny random configs of the real classes
with tokenizers built offline (image tokens included)."""

import numpy as np
import pytest

from studio.models import hf_vlm
from studio.models import tiny_vlm as tiny_vlm_mod
from tests.fixtures_models import counting, random_images

QUESTIONS = ["Is the door open?", "Is this light on ?", "does it look like a photo of a closed door ?"]


def _floats(imgs):
    return [im.astype(np.float32) / 255.0 for im in imgs]


@pytest.fixture(scope="module", params=list(tiny_vlm_mod.BUILDERS))
def vlm(request, _private_cache):
    folder = tiny_vlm_mod.build_vlm(request.param)
    return hf_vlm.load(f"hf-vlm:{folder}", str(folder), device="cpu")


def test_vision_runs_once_per_copy_not_per_question(vlm):
    imgs = _floats(random_images(5))
    lm = vlm.model.model.text_model if vlm.family == "idefics3" else vlm.model.model.language_model
    with counting(vlm.vision_module(), lm) as (vision, text):
        feats = vlm.encode_images(imgs)
        answers = vlm.answer(feats, QUESTIONS * 2)  # 6 questions
    # Idefics3's tower takes pixel_values (rows = copies); Qwen2-VL's takes flattened patches, 16 per 32×32 copy
    per_copy = 1 if vlm.family == "idefics3" else 16
    assert vision.calls == 2 and vision.rows == 5 * per_copy  # image_batch 4: two calls for five copies
    assert text.calls > 0 and text.rows >= 5 * 6  # the prefill alone has one row per (copy, question)
    assert len(answers) == 5 and all(len(row) == 6 for row in answers)
    assert len(feats) == 5


def test_a_chat_vlm_has_no_text_context_check_but_counts_its_prompt_tokens(vlm):
    """Thousands of tokens of context (SmolVLM 8k, Qwen2-VL 32k) against a question capped at 1000 characters:
    nothing to check, while the count is the whole chat prompt answer() feeds, image tokens included."""
    from studio.models import check_text_context

    assert vlm.text_context is None
    check_text_context(vlm, ["door " * 200])  # never refused
    ids = vlm.prompt_inputs(QUESTIONS[0])["input_ids"]
    assert vlm.text_tokens([QUESTIONS[0]]) == [len(ids)]
    assert len(ids) > ids.count(vlm.model.config.image_token_id) > 0


def test_prompt_carries_the_image_tokens(vlm):
    ids = vlm.prompt_inputs(QUESTIONS[0])["input_ids"]
    image_id = vlm.model.config.image_token_id
    assert ids.count(image_id) == 4  # 16 patches merged 2×2
    text = vlm.processor.tokenizer.decode(ids)
    assert ("<global-img>" in text) if vlm.family == "idefics3" else ("<|vision_start|>" in text)
    assert "door" in text and "open" in text


def _library_pixels(vlm, img):
    """The model's own forward inputs for one copy from our preprocessing (so both sides see the same pixels)."""
    x = vlm.preprocess.batch([img])
    if vlm.family == "idefics3":
        return {"pixel_values": x[:, None]}
    flat, grid = vlm._qwen_patches(x)
    return {"pixel_values": flat, "image_grid_thw": grid}


def test_answers_and_p_yes_match_the_librarys_own_generate(vlm):
    """Reused vision features and batched pairs give the text of model.generate(pixel_values=…) per pair, and
    P(yes) is the yes share of yes ∪ no tokens at the first generated position."""
    import torch

    imgs = _floats(random_images(3, seed=4))
    ours = vlm.answer(vlm.encode_images(imgs), QUESTIONS)
    tok = vlm.processor.tokenizer
    with torch.inference_mode():
        for i, img in enumerate(imgs):
            for j, q in enumerate(QUESTIONS):
                pr = vlm.prompt_inputs(q)
                ids = torch.tensor([pr["input_ids"]])
                extra = _library_pixels(vlm, img)
                if "mm_token_type_ids" in pr:
                    extra["mm_token_type_ids"] = torch.tensor([pr["mm_token_type_ids"]])
                out = vlm.model.generate(
                    input_ids=ids,
                    attention_mask=torch.ones_like(ids),
                    **extra,
                    max_new_tokens=hf_vlm.MAX_NEW_TOKENS,
                    do_sample=False,
                    num_beams=1,
                    output_logits=True,
                    return_dict_in_generate=True,
                    pad_token_id=vlm.pad_id,
                )
                ref = tok.decode(out.sequences[0, ids.shape[1] :], skip_special_tokens=True).strip()
                assert ours[i][j].text == ref
                probs = torch.softmax(out.logits[0][0].double(), dim=-1)
                yes = probs[vlm.yes_ids].sum()
                no = probs[vlm.no_ids].sum()
                assert ours[i][j].p_yes == pytest.approx(float(yes / (yes + no)), abs=1e-5)
    flat = [a.p_yes for row in ours for a in row]
    assert len({round(p, 4) for p in flat}) > 3  # depends on the image and the question


def test_yes_and_no_token_sets(vlm):
    tok = vlm.processor.tokenizer
    assert {tok.decode([i]).strip() for i in vlm.yes_ids} == {"yes", "Yes"}
    assert {tok.decode([i]).strip() for i in vlm.no_ids} == {"no", "No"}
    assert vlm.backend_info["yes_ids"] == vlm.yes_ids  # part of the cache identity


def test_tiny_folder_is_flagged_random(vlm):
    assert vlm.random_weights and "random weights" in vlm.card()["warning"]
    c = vlm.preprocess_contract()
    assert (c["height"], c["width"], c["resize_mode"]) == (32, 32, "squash")


def test_features_of_another_model_are_refused(vlm):
    from studio.models.base import VisionFeatures

    feats = vlm.encode_images(_floats(random_images(1)))
    with pytest.raises(ValueError, match="another model"):
        vlm.answer(VisionFeatures(feats.tensor, owner="someone else"), QUESTIONS)


def test_a_tokenizer_without_yes_is_refused():
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    tok = Tokenizer(models.WordLevel({"<unk>": 0, "no": 1, "door": 2}, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.WhitespaceSplit()
    fast = PreTrainedTokenizerFast(tokenizer_object=tok, unk_token="<unk>")
    with pytest.raises(ValueError, match="no single token for yes"):
        hf_vlm.answer_token_ids(fast)


def test_qwen_side_lies_on_the_grid():
    class IP:
        patch_size, merge_size = 14, 2
        size = {"shortest_edge": 56 * 56, "longest_edge": 28 * 28 * 1280}

    assert hf_vlm.qwen_side(IP()) == 448
    IP.size = {"shortest_edge": 56 * 56, "longest_edge": 300 * 300}
    assert hf_vlm.qwen_side(IP()) == 280


def test_hf_vlm_scores_tunes_exports_and_predicts_on_p_yes(tmp_path, capsys):
    """A tiny SmolVLM through the registry and the CLI: tune on P(yes), export, predict what tuning computed."""
    import json

    from studio.cli import main
    from studio.models import create_scorer
    from studio.project import PROJECT_FILE, load_project
    from studio.runtime import Recognizer
    from studio.tuning.pipeline import collect
    from studio.tuning.runs import latest_run
    from tests.test_vqa_score import _project

    folder = tiny_vlm_mod.build_vlm("idefics3")
    spec = f"hf-vlm:{folder}"
    scorer = create_scorer(spec, device="cpu")
    assert isinstance(scorer, hf_vlm.HFVLMScorer) and scorer.random_weights
    root = _project(tmp_path).root
    data = json.loads((root / PROJECT_FILE).read_text())
    data["settings"] = {**data.get("settings", {}), "n_rand": 2}
    (root / PROJECT_FILE).write_text(json.dumps(data))
    cache = ["--cache", str(tmp_path / "cache")]
    ga = ["--generations", "5", "--population", "20", "--no-progress"]
    assert main(["tune", str(root), "--model", spec, "--vqa-score", "p_yes", *ga, *cache]) == 0
    out = tmp_path / "door.json"
    assert main(["export", str(root), "--model", spec, "-o", str(out), "--prune-below", "0"]) == 0
    assert "WARNING" in capsys.readouterr().out  # random weights, said
    doc = json.loads(out.read_text())
    assert doc["decision"]["vqa_score"] == "p_yes" and doc["model_card"]["random_weights"] is True
    project = load_project(root)
    run = latest_run(project, spec)
    files = [project.images_dir / f for f in run.eval_ids]
    got = [p.score for p in Recognizer.load(out, scorer=scorer).predict_batch(files)]
    d = collect(project, scorer, cache=tmp_path / "cache", vqa_score="p_yes")
    np.testing.assert_allclose(got, d.eval.decision_scores(run.weights["opt"])[0], atol=1e-6)
