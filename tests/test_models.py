import json
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from studio.models import (
    MissingWeightsError,
    SpecError,
    create_scorer,
    known_specs,
    parse_answer,
    parse_spec,
)
from studio.models import tiny as tiny_mod
from studio.models.weights import sha256_file, sha256_weights
from tests import fixtures_models
from tests.fixtures_models import counting, random_images

# the session-wide tiny models (pytest finds fixtures by their name in the module)
tiny_itr = fixtures_models.tiny_itr
tiny_vqa = fixtures_models.tiny_vqa

REPO = Path(__file__).resolve().parents[1]


def _floats(imgs):
    return [im.astype(np.float32) / 255.0 for im in imgs]


# ---------------------------------------------------------------------------------------------- specs


@pytest.mark.parametrize(
    "spec, backend, kind",
    [
        ("openclip:ViT-B-32/openai", "openclip", "itr"),
        ("openclip:ViT-H-14/laion2b_s32b_b79k", "openclip", "itr"),
        ("openclip:ViT-B-32//abs/w.safetensors", "openclip", "itr"),
        ("hf-clip:openai/clip-vit-base-patch32", "hf-clip", "itr"),
        ("hf-vqa:Salesforce/blip-vqa-base", "hf-vqa", "vqa"),
        ("hf-vqa:/some/folder", "hf-vqa", "vqa"),
        ("hf-blip2:Salesforce/blip2-opt-2.7b", "hf-blip2", "vqa"),
        ("tiny:itr", "tiny", "itr"),
        ("tiny:vqa", "tiny", "vqa"),
    ],
)
def test_parse_spec(spec, backend, kind):
    ms = parse_spec(spec)
    assert (ms.backend, ms.kind) == (backend, kind)
    assert str(ms) == spec


@pytest.mark.parametrize("spec", ["clip", "ofa:whatever", "tiny:big", "openclip:ViT-B-32", "hf-vqa:", ""])
def test_unknown_spec_lists_the_known_forms(spec):
    with pytest.raises(SpecError) as info:
        create_scorer(spec)
    msg = str(info.value)
    assert repr(spec) in msg
    for form in (
        "openclip:ARCH/PRETRAINED",
        "hf-clip:REPO_OR_DIR",
        "hf-vqa:REPO_OR_DIR",
        "hf-blip2:REPO_OR_DIR",
    ):
        assert form in msg
    assert "tiny:itr" in msg and "tiny:vqa" in msg


# ---------------------------------------------------------------------------------------------- missing weights


@pytest.fixture
def empty_stores(tmp_path, monkeypatch):
    models, hf = tmp_path / "models", tmp_path / "hf"
    monkeypatch.setenv("STUDIO_MODELS", str(models))
    monkeypatch.setenv("HF_HOME", str(hf))
    monkeypatch.delenv("HF_HUB_CACHE", raising=False)
    monkeypatch.delenv("STUDIO_DOWNLOAD", raising=False)
    return models, hf


def test_missing_hf_weights_message_word_for_word(empty_stores):
    models, hf = empty_stores
    with pytest.raises(MissingWeightsError) as info:
        create_scorer("hf-vqa:Salesforce/blip-vqa-base")
    assert str(info.value) == (
        "no weights for model 'hf-vqa:Salesforce/blip-vqa-base' (transformers BlipForQuestionAnswering) on this "
        "machine.\n"
        "Looked for:\n"
        f"  - {models}/Salesforce/blip-vqa-base/ (config.json and model.safetensors or model.safetensors.index.json "
        "or pytorch_model.bin or pytorch_model.bin.index.json)\n"
        f"  - the Hugging Face cache {hf}/hub: Salesforce/blip-vqa-base\n"
        "To provide them:\n"
        f"  - copy the model folder (save_pretrained() output or a hub snapshot) to {models}/Salesforce/blip-vqa-base/ "
        "(set STUDIO_MODELS to use another folder laid out as <org>/<name>/)\n"
        "  - or fill the Hugging Face cache on a machine with internet (HF_HOME moves it): "
        "huggingface-cli download Salesforce/blip-vqa-base\n"
        "  - or load it once with internet: studio downloads missing weights unless HF_HUB_OFFLINE=1 or "
        "STUDIO_DOWNLOAD=0"
    )
    assert isinstance(info.value, FileNotFoundError)


def test_missing_openclip_weights_names_model_folder_and_hub_file(empty_stores):
    models, hf = empty_stores
    with pytest.raises(MissingWeightsError) as info:
        create_scorer("openclip:ViT-B-32/openai")
    err = info.value
    assert err.spec == "openclip:ViT-B-32/openai"
    assert err.what == "open_clip ViT-B-32, pretrained 'openai'"
    assert err.looked_for == [
        f"{models}/openclip/ViT-B-32/openai/ (a .safetensors, .bin, .pt, .pth checkpoint)",
        f"the Hugging Face cache {hf}/hub: timm/vit_base_patch32_clip_224.openai, file "
        "open_clip_model.safetensors or open_clip_pytorch_model.safetensors or open_clip_pytorch_model.bin",
    ]
    msg = str(err)
    assert msg.startswith(
        "no weights for model 'openclip:ViT-B-32/openai' (open_clip ViT-B-32, pretrained 'openai')"
    )
    assert f"copy the checkpoint into {models}/openclip/ViT-B-32/openai/ (set STUDIO_MODELS" in msg
    assert "huggingface-cli download timm/vit_base_patch32_clip_224.openai" in msg
    assert "HF_HOME" in msg and "HF_HUB_OFFLINE=1" in msg


def test_missing_local_file_names_it(tmp_path):
    path = tmp_path / "nowhere" / "w.safetensors"
    with pytest.raises(MissingWeightsError) as info:
        create_scorer(f"openclip:ViT-B-32/{path}")
    assert info.value.looked_for == [
        f"{path} (a file, or a folder holding a .safetensors, .bin, .pt, .pth checkpoint)"
    ]
    with pytest.raises(MissingWeightsError, match="must be a folder written by save_pretrained"):
        create_scorer(f"hf-vqa:{tmp_path}")


def test_found_but_broken_weights_name_the_model_and_path(tmp_path, tiny_itr, tiny_vqa):
    import shutil

    from studio.models import ModelLoadError

    good = tiny_mod.build_itr()
    bad = tmp_path / "itr" / good.name
    bad.parent.mkdir()
    shutil.copy(good.with_name(f"{tiny_mod.itr_arch()}.json"), bad.parent)
    bad.write_bytes(good.read_bytes()[:1000])  # a copy cut short
    spec = f"openclip:{tiny_mod.itr_arch()}/{bad}"
    with pytest.raises(ModelLoadError) as info:
        create_scorer(spec, device="cpu")
    assert str(info.value).startswith(
        f"model '{spec}': the weights at {bad} were found but cannot be loaded ("
    )
    assert "incomplete or corrupt" in str(info.value)

    folder = shutil.copytree(tiny_mod.build_vqa(), tmp_path / "vqa")
    (folder / "config.json").write_text('{"model_type": "blip"')
    with pytest.raises(
        ModelLoadError, match=re.escape(f"model 'hf-vqa:{folder}': the weights at {folder} were")
    ):
        create_scorer(f"hf-vqa:{folder}", device="cpu")


def test_a_cuda_device_without_a_gpu_is_said_before_loading(tiny_itr):
    import torch

    if torch.cuda.is_available():
        pytest.skip("this machine has a CUDA GPU")
    with pytest.raises(ValueError, match="device 'cuda': no CUDA GPU is usable on this machine"):
        create_scorer("tiny:vqa", device="cuda")


def test_opt_in_download_fails_cleanly_offline(empty_stores, monkeypatch):
    monkeypatch.setenv("STUDIO_DOWNLOAD", "1")
    monkeypatch.setenv("HF_HUB_OFFLINE", "1")  # the hub client refuses at once instead of reaching out
    with pytest.raises(MissingWeightsError) as info:
        create_scorer("hf-vqa:Salesforce/blip-vqa-base")
    assert "\nDownload failed: " in str(info.value)


def test_weights_found_in_the_models_folder(empty_stores, tiny_itr):
    models, _ = empty_stores
    # put the tiny weights where a user would put ViT-B-32/openai: the lookup finds them (the load then fails,
    # as it should, because the architecture does not match)
    folder = models / "openclip" / "ViT-B-32" / "openai"
    folder.mkdir(parents=True)
    (folder / "open_clip_model.safetensors").write_bytes(tiny_mod.build_itr().read_bytes())
    specs = {k.spec: k for k in known_specs()}
    assert specs["openclip:ViT-B-32/openai"].available
    assert specs["openclip:ViT-B-32/openai"].where == str(folder / "open_clip_model.safetensors")
    assert not specs["hf-vqa:Salesforce/blip-vqa-base"].available
    assert specs["tiny:itr"].available and "random weights" in specs["tiny:itr"].where


# ---------------------------------------------------------------------------------------------- sha256


def test_sha256_cached_by_path_size_mtime_inode_and_ctime(tmp_path):
    import hashlib

    f = tmp_path / "w.bin"
    f.write_bytes(b"a" * 1000)
    first = sha256_file(f)
    memo_path = Path(os.environ["STUDIO_CACHE"]) / "weights-sha256.json"
    memo = json.loads(memo_path.read_text())
    memo[str(f.resolve())]["sha256"] = "remembered"
    memo_path.write_text(json.dumps(memo))
    assert sha256_file(f) == "remembered", "an unchanged file is answered from the memo, not re-hashed"
    st = f.stat()
    f.write_bytes(b"b" * 1000)  # same size, the old mtime put back (cp -p, rsync -t): the ctime still moves
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    second = sha256_file(f)
    assert second != first and second == hashlib.sha256(b"b" * 1000).hexdigest()
    memo = json.loads(memo_path.read_text())
    assert memo[str(f.resolve())]["sha256"] == second


# ---------------------------------------------------------------------------------------------- tiny ITR


def test_tiny_itr_is_open_clip_through_the_file_path(tiny_itr):
    from studio.models.openclip_backend import OpenClipScorer

    assert isinstance(tiny_itr, OpenClipScorer) and tiny_itr.kind == "itr"
    assert tiny_itr.random_weights and "random weights" in tiny_itr.card()["warning"]
    weights = tiny_mod.build_itr()
    assert weights.parent.parent == Path(os.environ["STUDIO_CACHE"]) / "tiny"
    assert tiny_itr.weights_sha256 == sha256_weights(weights)
    same = create_scorer(f"openclip:{tiny_mod.itr_arch()}/{weights}", device="cpu")
    imgs = _floats(random_images(3))
    assert np.array_equal(same.embed_images(imgs), tiny_itr.embed_images(imgs))
    assert same.weights_sha256 == tiny_itr.weights_sha256
    assert same.cache_identity() == tiny_itr.cache_identity()


def test_tiny_itr_embeddings(tiny_itr):
    imgs = _floats(random_images(5, size=(30, 50)))
    emb = tiny_itr.embed_images(imgs)
    assert emb.shape == (5, 16) and emb.dtype == np.float32
    assert np.allclose(np.linalg.norm(emb, axis=1), 1.0, atol=1e-5)
    assert np.array_equal(emb, tiny_itr.embed_images(imgs))  # deterministic (eval mode, no dropout)
    assert np.allclose(tiny_itr.embed_images(imgs[2:3]), emb[2:3], atol=1e-5)  # batching changes nothing
    assert not np.allclose(emb[0], emb[1])
    txt = tiny_itr.embed_texts(["an open door", "a closed door", "an open door"])
    assert txt.shape == (3, 16) and txt.dtype == np.float32
    assert np.allclose(np.linalg.norm(txt, axis=1), 1.0, atol=1e-5)
    assert np.array_equal(txt[0], txt[2]) and not np.allclose(txt[0], txt[1])
    assert tiny_itr.embed_texts([]).shape == (0, 16)
    with pytest.raises(ValueError, match="uint8"):
        tiny_itr.embed_images(random_images(1))


def test_tiny_builds_are_deterministic(tmp_path, monkeypatch, tiny_itr, tiny_vqa):
    monkeypatch.setenv("STUDIO_CACHE", str(tmp_path))
    assert sha256_weights(tiny_mod.build_itr()) == tiny_itr.weights_sha256
    assert sha256_weights(tiny_mod.build_vqa()) == tiny_vqa.weights_sha256


def test_preprocess_contract_and_values(tiny_itr):
    c = tiny_itr.preprocess_contract()
    assert c["colour_order"] == "RGB"
    assert (c["height"], c["width"], c["resize_mode"], c["crop"]) == (32, 32, "shortest", "center")
    assert c["mean"] == pytest.approx([0.48145466, 0.4578275, 0.40821073])
    assert c["std"] == pytest.approx([0.26862954, 0.26130258, 0.27577711])
    json.dumps(c)  # goes into the recognizer JSON as is
    flat = np.full((40, 90, 3), 0.25, np.float32)
    x = tiny_itr.preprocess.batch([flat])
    assert tuple(x.shape) == (1, 3, 32, 32)
    want = (0.25 - np.array(c["mean"])) / np.array(c["std"])
    assert np.allclose(x[0].mean(dim=(1, 2)).numpy(), want, atol=1e-5)
    # centre crop: a wide image whose middle is white and sides black keeps only the white
    wide = np.zeros((32, 96, 3), np.float32)
    wide[:, 32:64] = 1.0
    y = tiny_itr.preprocess.batch([wide])[0].numpy()
    assert np.allclose(y, ((1.0 - np.array(c["mean"])) / np.array(c["std"]))[:, None, None], atol=1e-4)


def test_hf_clip_folder(tmp_path):
    """A tiny transformers CLIPModel saved with save_pretrained loads through hf-clip:<folder>."""
    from tokenizers import Tokenizer, models, pre_tokenizers, processors
    from transformers import CLIPConfig, CLIPImageProcessor, CLIPModel, PreTrainedTokenizerFast

    words = ["<pad>", "<unk>", "<bos>", "<eos>", "a", "open", "closed", "door", "photo", "of", "the"]
    vocab = {w: i for i, w in enumerate(words)}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Whitespace()
    tok.post_processor = processors.TemplateProcessing(
        single="<bos> $A <eos>", special_tokens=[("<bos>", 2), ("<eos>", 3)]
    )
    PreTrainedTokenizerFast(
        tokenizer_object=tok, unk_token="<unk>", pad_token="<pad>", bos_token="<bos>", eos_token="<eos>"
    ).save_pretrained(tmp_path)
    cfg = CLIPConfig(
        text_config=dict(
            vocab_size=len(words),
            hidden_size=16,
            intermediate_size=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            max_position_embeddings=16,
            bos_token_id=2,
            eos_token_id=3,
            pad_token_id=0,
        ),
        vision_config=dict(
            hidden_size=16,
            intermediate_size=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            image_size=32,
            patch_size=8,
        ),
        projection_dim=8,
    )
    import torch

    torch.manual_seed(0)
    CLIPModel(cfg).save_pretrained(tmp_path)
    CLIPImageProcessor(size={"shortest_edge": 40}, crop_size={"height": 32, "width": 32}).save_pretrained(
        tmp_path
    )
    scorer = create_scorer(f"hf-clip:{tmp_path}", device="cpu")
    assert scorer.kind == "itr"
    c = scorer.preprocess_contract()
    assert (c["height"], c["width"], c["resize_mode"], c["short_side"]) == (32, 32, "shortest", 40)
    emb = scorer.embed_images(_floats(random_images(3)))
    txt = scorer.embed_texts(["open door", "a photo of the closed door"])
    assert emb.shape == (3, 8) and txt.shape == (2, 8)
    assert np.allclose(np.linalg.norm(emb, axis=1), 1, atol=1e-5)
    assert np.allclose(np.linalg.norm(txt, axis=1), 1, atol=1e-5)
    assert not np.allclose(txt[0], txt[1])
    # the text context is the tower's positions (embed_texts truncates there); counts include <bos> and <eos>
    assert scorer.text_context == 16
    assert scorer.text_tokens(["open door", "a photo of the closed door"]) == [4, 8]
    from studio.models import PromptTooLongError, check_text_context

    with pytest.raises(PromptTooLongError, match="is 17 tokens"):
        check_text_context(scorer, ["door " * 15])


# ---------------------------------------------------------------------------------------------- tiny VQA


QUESTIONS = ["Is the door open ?", "Is this door closed ?", "Does this image look like a door is open ?"]


def test_tiny_vqa_is_blip_through_the_folder_path(tiny_vqa):
    from studio.models.hf_vqa import BlipVQAScorer

    assert isinstance(tiny_vqa, BlipVQAScorer) and tiny_vqa.kind == "vqa" and tiny_vqa.random_weights
    folder = tiny_mod.build_vqa()
    assert (folder / "config.json").is_file() and (folder / "tokenizer.json").is_file()
    same = create_scorer(f"hf-vqa:{folder}", device="cpu")
    imgs = _floats(random_images(2))
    a = same.answer(same.encode_images(imgs), QUESTIONS)
    b = tiny_vqa.answer(tiny_vqa.encode_images(imgs), QUESTIONS)
    assert a == b
    assert same.cache_identity() == tiny_vqa.cache_identity()


def test_vision_runs_once_per_copy_not_per_question(tiny_vqa):
    imgs = _floats(random_images(5))
    m = tiny_vqa.model
    with counting(m.vision_model, m.text_encoder) as (vision, text):
        feats = tiny_vqa.encode_images(imgs)
        answers = tiny_vqa.answer(feats, QUESTIONS * 2)  # 6 questions
    assert vision.rows == 5  # copies, not copies × questions (30)
    assert text.rows == 5 * 6
    assert len(answers) == 5 and all(len(row) == 6 for row in answers)


def test_answers_match_the_librarys_own_generate(tiny_vqa):
    """Reusing the vision features and batching padded questions gives the answers of model.generate per pair."""
    import torch

    imgs = _floats(random_images(3, seed=5))
    ours = tiny_vqa.answer(tiny_vqa.encode_images(imgs), QUESTIONS)
    m, tok = tiny_vqa.model, tiny_vqa.tokenizer
    with torch.inference_mode():
        for i, img in enumerate(imgs):
            pixels = tiny_vqa.preprocess.batch([img])
            for j, q in enumerate(QUESTIONS):
                enc = tok(q, return_tensors="pt")
                out = m.generate(
                    input_ids=enc["input_ids"],
                    pixel_values=pixels,
                    max_new_tokens=8,
                    do_sample=False,
                    num_beams=1,
                )
                ref = tok.decode(out[0, 1:], skip_special_tokens=True).strip()
                assert ours[i][j].text == ref


def test_both_answer_modes(tiny_vqa):
    imgs = _floats(random_images(8, seed=1))
    rows = tiny_vqa.answer(tiny_vqa.encode_images(imgs), QUESTIONS + ["is the light on ?"])
    flat = [a for row in rows for a in row]
    for a in flat:
        assert a.parsed == parse_answer(a.text)
        assert 0.0 <= a.p_yes <= 1.0
    parsed = [a.parsed for a in flat]
    # the tiny vocabulary makes yes and no common, so the parse and both states are exercised for real
    assert parsed.count("yes") >= 3 and parsed.count("no") >= 3
    assert len({a.text for a in flat}) > 3  # answers depend on the image and the question
    assert len({round(a.p_yes, 4) for a in flat}) > 3


def test_features_are_checked_against_their_model(tiny_vqa, tiny_itr):
    from studio.models.base import VisionFeatures

    feats = tiny_vqa.encode_images(_floats(random_images(1)))
    with pytest.raises(ValueError, match="another model"):
        tiny_vqa.answer(VisionFeatures(feats.tensor, owner="someone else"), QUESTIONS)
    assert tiny_vqa.answer(feats, []) == [[]]


def test_vqa_contract(tiny_vqa):
    c = tiny_vqa.preprocess_contract()
    assert (c["colour_order"], c["height"], c["width"], c["resize_mode"], c["crop"]) == (
        "RGB",
        32,
        32,
        "squash",
        "none",
    )
    assert c["mean"] == pytest.approx([0.48145466, 0.4578275, 0.40821073])


# ---------------------------------------------------------------------------------------------- import hygiene


def test_models_and_augment_import_without_studio_extras():
    code = (
        "import sys, studio.models, studio.augment, studio.models.hf_vqa, studio.models.openclip_backend, "
        "studio.models.tiny, studio.models.hf_clip\n"
        "bad = [m for m in ('diskcache', 'deap', 'viser', 'tqdm', 'torch', 'open_clip', 'transformers') "
        "if m in sys.modules]\n"
        "print(','.join(bad))"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == ""


def test_hf_blip2_folder_matches_the_librarys_generate(tmp_path):
    """A tiny BLIP-2 (OPT language model) through hf-blip2:<folder>: vision + Q-Former once per copy, and the
    same answers as Blip2ForConditionalGeneration.generate for each (image, question)."""
    import torch
    from tokenizers import Tokenizer, normalizers, pre_tokenizers, processors
    from tokenizers import models as tok_models
    from transformers import (
        Blip2Config,
        Blip2ForConditionalGeneration,
        BlipImageProcessor,
        PreTrainedTokenizerFast,
    )

    words = ["<pad>", "</s>", "<unk>", "<image>", "question", ":", "answer", "yes", "no", "is", "the", "door"]
    words += ["open", "closed", "?"]
    vocab = {w: i for i, w in enumerate(words)}
    tok = Tokenizer(tok_models.WordLevel(vocab, unk_token="<unk>"))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [pre_tokenizers.WhitespaceSplit(), pre_tokenizers.Punctuation()]
    )
    tok.post_processor = processors.TemplateProcessing(single="</s> $A", special_tokens=[("</s>", 1)])
    PreTrainedTokenizerFast(
        tokenizer_object=tok, unk_token="<unk>", pad_token="<pad>", bos_token="</s>", eos_token="</s>"
    ).save_pretrained(tmp_path)
    small = dict(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2)
    cfg = Blip2Config(
        vision_config=dict(**small, image_size=32, patch_size=8),
        qformer_config=dict(
            **small, vocab_size=len(words), encoder_hidden_size=16, max_position_embeddings=32
        ),
        text_config=dict(
            model_type="opt",
            vocab_size=len(words),
            hidden_size=16,
            ffn_dim=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            max_position_embeddings=64,
            word_embed_proj_dim=16,
            bos_token_id=1,
            eos_token_id=1,
            pad_token_id=0,
            init_std=0.5,
        ),
        num_query_tokens=4,
        image_token_index=3,
    )
    torch.manual_seed(0)
    Blip2ForConditionalGeneration(cfg).save_pretrained(tmp_path)
    BlipImageProcessor(size={"height": 32, "width": 32}).save_pretrained(tmp_path)

    scorer = create_scorer(f"hf-blip2:{tmp_path}", device="cpu")
    assert scorer.kind == "vqa"
    imgs = _floats(random_images(3))
    questions = ["Is the door open?", "Is the door closed ?", "is open?"]
    m = scorer.model
    with counting(m.vision_model, m.language_model) as (vision, lm):
        ours = scorer.answer(scorer.encode_images(imgs), questions)
    assert vision.rows == 3
    assert lm.calls > 0
    with torch.inference_mode():
        for i, img in enumerate(imgs):
            pixels = scorer.preprocess.batch([img])
            for j, q in enumerate(questions):
                ids = [3] * 4 + scorer.tokenizer(scorer.prompt_format.format(q))["input_ids"]
                out = m.generate(
                    pixel_values=pixels,
                    input_ids=torch.tensor([ids]),
                    max_new_tokens=8,
                    do_sample=False,
                    num_beams=1,
                )
                ref = scorer.tokenizer.decode(out[0, len(ids) :], skip_special_tokens=True).strip()
                assert ours[i][j].text == ref
                assert 0.0 <= ours[i][j].p_yes <= 1.0
    # a question counts with its 4 query tokens and "Question: … Answer:" (</s> question : … answer :), against
    # the OPT positions less the MAX_NEW_TOKENS of the answer
    assert scorer.text_context == 64 - 8
    assert scorer.text_tokens(["Is the door open?"]) == [4 + 10]


@pytest.mark.parametrize(
    ("env", "allowed"),
    [
        ({}, True),
        ({"HF_HUB_OFFLINE": "1"}, False),
        ({"TRANSFORMERS_OFFLINE": "1"}, False),
        ({"STUDIO_DOWNLOAD": "0"}, False),
        ({"STUDIO_DOWNLOAD": "1", "HF_HUB_OFFLINE": "1"}, True),
    ],
)
def test_downloads_are_the_normal_way_unless_offline(monkeypatch, env, allowed):
    from studio.models.weights import download_allowed

    for key in ("STUDIO_DOWNLOAD", "HF_HUB_OFFLINE", "TRANSFORMERS_OFFLINE"):
        monkeypatch.delenv(key, raising=False)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    assert download_allowed() is allowed


def test_a_tiny_model_built_under_a_callers_skipped_init_still_has_the_golden_files_weights(
    tmp_path, monkeypatch
):
    """The tiny models' random init is their weights (every golden file records their sha256): a build must not
    inherit its caller's torch state — here a skipped_random_init the calling thread holds, which would leave
    torch.empty's memory as the weights in the cache for the rest of its life."""
    from studio.models.openclip_backend import skipped_random_init

    monkeypatch.setenv("STUDIO_CACHE", str(tmp_path / "cache"))
    golden = json.loads((Path(__file__).parent / "golden" / "tiny-itr-door.json").read_text())
    with skipped_random_init():
        weights = tiny_mod.build_itr()
    assert sha256_weights(weights) == golden["model"]["weights_sha256"]
