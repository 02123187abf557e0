"""Tiny random-weight chat VLMs of the real classes (Idefics3 = SmolVLM, Qwen2-VL), for the hf-vlm tests.

Each is a save_pretrained folder with a tokenizer built offline (the `tokenizers` package: a word-level
vocabulary holding the model's image and chat tokens), its processor and a chat template, loaded back through
`hf-vlm:<folder>` exactly as a downloaded model is. Their answers mean nothing (the folder carries TINY_MARKER).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

from studio.models.base import quiet_transformers
from studio.models.hf_vlm import TINY_MARKER
from studio.models.tiny import _seeded, tiny_dir

VERSION = 1
SIDE = 32  # pixels; 4×4 patches of 8
WORDS = ["yes", "no", "Yes", "No", "is", "the", "a", "this", "door", "open", "closed", "light", "on", "off"]
WORDS += ["does", "image", "look", "like", "photo", "of", "it", "?", ".", ",", ":"]
IDEFICS3_SPECIAL = ["<pad>", "<unk>", "<|im_start|>", "<end_of_utterance>", "<fake_token_around_image>"]
IDEFICS3_SPECIAL += ["<image>", "<global-img>", "User", "Assistant"]
QWEN_SPECIAL = ["<|endoftext|>", "<unk>", "<|im_start|>", "<|im_end|>", "<|vision_start|>", "<|vision_end|>"]
QWEN_SPECIAL += ["<|image_pad|>", "<|video_pad|>", "user", "assistant", "system"]
IDEFICS3_TEMPLATE = (
    "{% for message in messages %}<|im_start|>{{ message['role'] | capitalize }}:"
    "{% for line in message['content'] %}{% if line['type'] == 'text' %}{{ line['text'] }}"
    "{% elif line['type'] == 'image' %}<image>{% endif %}{% endfor %}<end_of_utterance>\n{% endfor %}"
    "{% if add_generation_prompt %}Assistant:{% endif %}"
)
QWEN_TEMPLATE = (
    "{% for message in messages %}<|im_start|>{{ message['role'] }}\n"
    "{% for c in message['content'] %}{% if c['type'] == 'image' %}<|vision_start|><|image_pad|><|vision_end|>"
    "{% elif c['type'] == 'text' %}{{ c['text'] }}{% endif %}{% endfor %}<|im_end|>\n{% endfor %}"
    "{% if add_generation_prompt %}<|im_start|>assistant\n{% endif %}"
)
INIT_STD = 0.5  # wider than transformers' 0.02, so answers depend on the image and the question


def _tokenizer(special: list[str], pad: str, eos: str):
    from tokenizers import Tokenizer, models, pre_tokenizers
    from transformers import PreTrainedTokenizerFast

    vocab = {w: i for i, w in enumerate(special + WORDS)}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="<unk>"))
    tok.pre_tokenizer = pre_tokenizers.Sequence(
        [pre_tokenizers.WhitespaceSplit(), pre_tokenizers.Punctuation()]
    )
    extra = [s for s in special if s.startswith("<") and s not in (pad, "<unk>")]
    fast = PreTrainedTokenizerFast(
        tokenizer_object=tok, unk_token="<unk>", pad_token=pad, eos_token=eos, additional_special_tokens=extra
    )
    return fast, vocab


def _idefics3():
    from transformers import (
        Idefics3Config,
        Idefics3ForConditionalGeneration,
        Idefics3ImageProcessor,
        Idefics3Processor,
    )

    tokenizer, vocab = _tokenizer(IDEFICS3_SPECIAL, "<pad>", "<end_of_utterance>")
    small = dict(hidden_size=16, intermediate_size=32, num_hidden_layers=1, num_attention_heads=2)
    config = Idefics3Config(
        vision_config=dict(**small, image_size=SIDE, patch_size=8, initializer_range=INIT_STD),
        text_config=dict(
            model_type="llama",
            vocab_size=len(vocab),
            **small,
            num_key_value_heads=2,
            max_position_embeddings=128,
            pad_token_id=vocab["<pad>"],
            bos_token_id=vocab["<|im_start|>"],
            eos_token_id=vocab["<end_of_utterance>"],
            initializer_range=INIT_STD,
        ),
        scale_factor=2,  # 16 patches → 4 image tokens
        image_token_id=vocab["<image>"],
        initializer_range=INIT_STD,
    )
    model = Idefics3ForConditionalGeneration(config)
    ip = Idefics3ImageProcessor(
        do_image_splitting=False, size={"longest_edge": SIDE}, max_image_size={"longest_edge": SIDE}
    )
    processor = Idefics3Processor(
        image_processor=ip, tokenizer=tokenizer, image_seq_len=4, chat_template=IDEFICS3_TEMPLATE
    )
    return model, processor


def _qwen2_vl():
    from transformers import (
        Qwen2VLConfig,
        Qwen2VLForConditionalGeneration,
        Qwen2VLImageProcessor,
        Qwen2VLProcessor,
        Qwen2VLVideoProcessor,
    )

    tokenizer, vocab = _tokenizer(QWEN_SPECIAL, "<|endoftext|>", "<|im_end|>")
    ids = dict(
        bos_token_id=vocab["<|im_start|>"],
        eos_token_id=vocab["<|im_end|>"],
        pad_token_id=vocab["<|endoftext|>"],
    )
    config = Qwen2VLConfig(
        vision_config=dict(
            depth=1,
            embed_dim=16,
            hidden_size=16,
            num_heads=2,
            mlp_ratio=2,
            patch_size=8,
            spatial_merge_size=2,
            temporal_patch_size=2,
            in_channels=3,
            initializer_range=INIT_STD,
        ),
        text_config=dict(
            vocab_size=len(vocab),
            hidden_size=16,
            intermediate_size=32,
            num_hidden_layers=1,
            num_attention_heads=2,
            num_key_value_heads=2,
            max_position_embeddings=256,
            rope_parameters={"rope_type": "default", "mrope_section": [1, 1, 2], "rope_theta": 10000.0},
            initializer_range=INIT_STD,
            **ids,
        ),
        image_token_id=vocab["<|image_pad|>"],
        video_token_id=vocab["<|video_pad|>"],
        vision_start_token_id=vocab["<|vision_start|>"],
        vision_end_token_id=vocab["<|vision_end|>"],
        initializer_range=INIT_STD,
        **ids,
    )
    model = Qwen2VLForConditionalGeneration(config)
    grid = dict(patch_size=8, merge_size=2, temporal_patch_size=2)
    ip = Qwen2VLImageProcessor(min_pixels=SIDE * SIDE, max_pixels=SIDE * SIDE, **grid)
    processor = Qwen2VLProcessor(
        image_processor=ip,
        tokenizer=tokenizer,
        video_processor=Qwen2VLVideoProcessor(**grid),
        chat_template=QWEN_TEMPLATE,
    )
    return model, processor


BUILDERS = {"idefics3": _idefics3, "qwen2_vl": _qwen2_vl}


def build_vlm(family: str, seed: int = 0) -> Path:
    """The save_pretrained folder of a tiny `family` VLM (built on first use, renamed into place whole)."""
    if family not in BUILDERS:
        raise ValueError(f"no tiny VLM of family {family!r}; there are {', '.join(BUILDERS)}")
    final = tiny_dir() / f"vlm-{family}-v{VERSION}-s{seed}"
    if (final / "config.json").is_file() and (final / "model.safetensors").is_file():
        return final
    with _seeded(seed):
        model, processor = BUILDERS[family]()
    model.eval()
    tiny_dir().mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=tiny_dir()))
    try:
        with quiet_transformers():
            model.save_pretrained(tmp)
        processor.save_pretrained(tmp)
        (tmp / TINY_MARKER).write_text(
            f"tiny {family} VLM seed {seed}: random weights, built by studio.models.tiny_vlm. Its answers mean nothing.\n"
        )
        try:
            os.replace(tmp, final)
        except OSError:  # another process finished first: keep theirs
            if not (final / "config.json").is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return final
