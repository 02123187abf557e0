"""transformers VQA models: BLIP VQA (BlipForQuestionAnswering) and BLIP-2 (Blip2ForConditionalGeneration).

The vision encoder is the expensive half (BLIP base on a CPU: ~1.1 s a copy against ~0.16 s a question), so
`encode_images` runs it once per image copy and `answer` reuses those features for every question, batched over
(copy, question) pairs. Both answer modes come from one greedy decode: the text (parsed to yes/no/invalid) and the
first step's logits (P(yes) against "no").
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from studio.models.answers import parse_answer
from studio.models.base import (
    Answer,
    VisionFeatures,
    VQAScorer,
    as_float_images,
    as_input_tensor,
    chunks,
    loading,
    pick_device,
    quiet_transformers,
    torch_inference,
)
from studio.models.preprocess import from_hf_config
from studio.models.weights import locate_hf, sha256_weights

if TYPE_CHECKING:
    from studio.models.registry import ModelSpec

MAX_NEW_TOKENS = 8  # yes/no answers are one or two words; "this door is open" fits too


def _read_preprocessor(folder: Path, spec: str) -> dict:
    path = folder / "preprocessor_config.json"
    if not path.is_file():
        raise FileNotFoundError(f"model '{spec}': {path} is missing (the image preprocessing settings)")
    cfg = json.loads(path.read_text())
    return cfg.get("image_processor", cfg)  # a processor_config.json nests it


def _first_token(tokenizer, word: str) -> int:
    ids = tokenizer(word, add_special_tokens=False)["input_ids"]
    if not ids:
        raise ValueError(f"the tokenizer cannot encode {word!r}")
    return int(ids[0])


def _p_yes(first_logits, yes_id: int, no_id: int) -> np.ndarray:
    import torch

    pair = first_logits[:, [yes_id, no_id]].float()
    return torch.softmax(pair, dim=-1)[:, 0].cpu().numpy()


class BlipVQAScorer(VQAScorer):
    """BLIP VQA: vision_model once per copy; text_encoder + text_decoder per (copy, question) batch."""

    model = None
    tokenizer = None
    image_batch: int = 8
    pair_batch: int = 32

    @torch_inference
    def encode_images(self, images: Sequence[np.ndarray]) -> VisionFeatures:
        imgs = as_float_images(images)
        return self.encode_inputs(self.preprocess.batch(imgs) if imgs else None)

    @torch_inference
    def encode_inputs(self, inputs) -> VisionFeatures:
        """Model inputs (n, 3, H, W), already preprocessed (torch tensor or float32 array) → features."""
        import torch

        inputs = as_input_tensor(inputs)
        parts = []
        for a, b in chunks(0 if inputs is None else len(inputs), self.image_batch):
            x = inputs[a:b].to(self.device, self.model.dtype)
            parts.append(self.model.vision_model(pixel_values=x)[0])
        if not parts:
            raise ValueError("no images to encode")
        return VisionFeatures(torch.cat(parts), owner=self.cache_identity())

    @property
    def text_context(self) -> int | None:
        """The question encoder's position embeddings (512 for BLIP base, 32 for tiny:vqa): a longer question
        fails inside the model with an indexing error."""
        return int(self.model.config.text_config.max_position_embeddings)

    def text_tokens(self, texts: Sequence[str]) -> list[int]:
        return [len(self.tokenizer(q, verbose=False)["input_ids"]) for q in texts]

    @torch_inference
    def answer(self, features: VisionFeatures, questions: Sequence[str]) -> list[list[Answer]]:
        self._check_features(features)
        token_lists = [self.tokenizer(q)["input_ids"] for q in questions]
        return _answer_grouped(self, features, token_lists, self._run_pairs)

    def _run_pairs(self, image_embeds, q_ids):
        """Answers for a batch of (copy, question) pairs whose questions have the same length (no padding)."""
        import torch

        cfg = self.model.config.text_config
        ones = torch.ones(image_embeds.shape[:-1], dtype=torch.long, device=self.device)
        question_embeds = self.model.text_encoder(
            input_ids=q_ids,
            attention_mask=torch.ones_like(q_ids),
            encoder_hidden_states=image_embeds,
            encoder_attention_mask=ones,
            return_dict=False,
        )[0]
        bos = torch.full((q_ids.shape[0], 1), self.model.decoder_start_token_id, device=self.device)
        out = self.model.text_decoder.generate(
            input_ids=bos,
            eos_token_id=cfg.sep_token_id,
            pad_token_id=cfg.pad_token_id,
            encoder_hidden_states=question_embeds,
            encoder_attention_mask=torch.ones_like(q_ids),
            max_new_tokens=MAX_NEW_TOKENS,
            do_sample=False,
            num_beams=1,
            output_logits=True,
            return_dict_in_generate=True,
        )
        texts = self.tokenizer.batch_decode(out.sequences[:, 1:], skip_special_tokens=True)
        return texts, _p_yes(out.logits[0], self.yes_id, self.no_id)


def _answer_grouped(
    scorer, features: VisionFeatures, token_lists: list[list[int]], run_pairs
) -> list[list[Answer]]:
    """Every (copy, question) pair, batched; questions of one token length go together so nothing is padded.

    Padding is avoided rather than masked: BLIP's text decoder in transformers does not mask padded question
    tokens in its cross-attention, so a padded batch answered differently from the same questions one by one.
    """
    import torch

    n_img, n_q = len(features), len(token_lists)
    out: list[list[Answer | None]] = [[None] * n_q for _ in range(n_img)]
    groups: dict[int, list[int]] = {}
    for j, ids in enumerate(token_lists):
        groups.setdefault(len(ids), []).append(j)
    for js in groups.values():
        ids = torch.tensor([token_lists[j] for j in js], dtype=torch.long, device=scorer.device)
        g = len(js)
        for a, b in chunks(n_img * g, scorer.pair_batch):  # pair p is (copy p // g, question js[p % g])
            idx = torch.arange(a, b, device=scorer.device)
            texts, probs = run_pairs(features.tensor[idx // g], ids[idx % g])
            for p, text, prob in zip(range(a, b), texts, probs, strict=True):
                out[p // g][js[p % g]] = Answer(text.strip(), parse_answer(text), float(prob))
    return out  # type: ignore[return-value]


def load_blip(
    spec: str,
    repo_or_dir: str,
    *,
    device: str | None = None,
    random_weights: bool = False,
    description: str = "",
) -> BlipVQAScorer:
    from transformers import AutoTokenizer, BlipForQuestionAnswering

    folder = locate_hf(spec, repo_or_dir, "transformers BlipForQuestionAnswering")
    device = pick_device(device)
    with quiet_transformers(), loading(spec, folder):
        model = BlipForQuestionAnswering.from_pretrained(folder, local_files_only=True).to(device).eval()
        tokenizer = AutoTokenizer.from_pretrained(folder, local_files_only=True)
    scorer = BlipVQAScorer(
        spec=spec,
        weights_sha256=sha256_weights(folder),
        device=device,
        preprocess=from_hf_config(_read_preprocessor(folder, spec)),
        random_weights=random_weights,
        description=description or f"BLIP VQA from {repo_or_dir}",
        backend_info={
            "backend": "transformers-blip-vqa",
            "max_new_tokens": MAX_NEW_TOKENS,
            "decode": "greedy",
        },
    )
    scorer.model, scorer.tokenizer = model, tokenizer
    scorer.yes_id, scorer.no_id = _first_token(tokenizer, "yes"), _first_token(tokenizer, "no")
    scorer.image_batch, scorer.pair_batch = (8, 32) if device == "cpu" else (32, 256)
    return scorer


class Blip2Scorer(VQAScorer):
    """BLIP-2: vision_model + Q-Former + projection once per copy; the language model per (copy, question)."""

    model = None
    tokenizer = None
    prompt_format: str = "Question: {} Answer:"
    image_batch: int = 4
    pair_batch: int = 16

    @torch_inference
    def encode_images(self, images: Sequence[np.ndarray]) -> VisionFeatures:
        imgs = as_float_images(images)
        return self.encode_inputs(self.preprocess.batch(imgs) if imgs else None)

    @torch_inference
    def encode_inputs(self, inputs) -> VisionFeatures:
        """Model inputs (n, 3, H, W), already preprocessed (torch tensor or float32 array) → features."""
        import torch

        m = self.model
        inputs = as_input_tensor(inputs)
        parts = []
        for a, b in chunks(0 if inputs is None else len(inputs), self.image_batch):
            x = inputs[a:b].to(self.device, m.dtype)
            image_embeds = m.vision_model(pixel_values=x, return_dict=True).last_hidden_state
            image_mask = torch.ones(image_embeds.shape[:-1], dtype=torch.long, device=self.device)
            query = m.qformer(
                query_embeds=m.query_tokens.expand(image_embeds.shape[0], -1, -1),
                encoder_hidden_states=image_embeds,
                encoder_attention_mask=image_mask,
                return_dict=True,
            ).last_hidden_state
            parts.append(m.language_projection(query.to(image_embeds.dtype)))
        if not parts:
            raise ValueError("no images to encode")
        return VisionFeatures(torch.cat(parts), owner=self.cache_identity())

    @property
    def text_context(self) -> int | None:
        """The language model's positions less the answer's MAX_NEW_TOKENS (OPT: 2048); None for a language model
        without absolute positions (Flan-T5's relative ones)."""
        n = getattr(self.model.config.text_config, "max_position_embeddings", None)
        return int(n) - MAX_NEW_TOKENS if n else None

    def text_tokens(self, texts: Sequence[str]) -> list[int]:
        """The query tokens standing for the image plus the "Question: … Answer:" prompt, as answer() builds it."""
        n_query = int(self.model.config.num_query_tokens)
        return [
            n_query + len(self.tokenizer(self.prompt_format.format(q), verbose=False)["input_ids"])
            for q in texts
        ]

    @torch_inference
    def answer(self, features: VisionFeatures, questions: Sequence[str]) -> list[list[Answer]]:
        self._check_features(features)
        n_query = features.tensor.shape[1]
        image_token = self.model.config.image_token_id
        token_lists = [
            [image_token] * n_query + self.tokenizer(self.prompt_format.format(q))["input_ids"]
            for q in questions
        ]
        return _answer_grouped(self, features, token_lists, self._run_pairs)

    def _run_pairs(self, vis, ids):
        m = self.model
        inputs_embeds = m.get_input_embeddings()(ids)
        image_mask = (ids == m.config.image_token_id).unsqueeze(-1)
        inputs_embeds = inputs_embeds.masked_scatter(image_mask, vis.to(inputs_embeds.dtype))
        pad = self.tokenizer.pad_token_id if self.tokenizer.pad_token_id is not None else 0
        out = m.language_model.generate(
            inputs_embeds=inputs_embeds,
            attention_mask=ids.new_ones(ids.shape),
            max_new_tokens=MAX_NEW_TOKENS,
            do_sample=False,
            num_beams=1,
            output_logits=True,
            return_dict_in_generate=True,
            pad_token_id=pad,
        )
        texts = self.tokenizer.batch_decode(out.sequences, skip_special_tokens=True)
        return texts, _p_yes(out.logits[0], self.yes_id, self.no_id)


def load_blip2(
    spec: str,
    repo_or_dir: str,
    *,
    device: str | None = None,
    random_weights: bool = False,
    description: str = "",
) -> Blip2Scorer:
    import torch
    from transformers import AutoTokenizer, Blip2ForConditionalGeneration

    folder = locate_hf(spec, repo_or_dir, "transformers Blip2ForConditionalGeneration")
    device = pick_device(device)
    dtype = torch.float16 if device.startswith("cuda") else torch.float32
    with quiet_transformers(), loading(spec, folder):
        model = Blip2ForConditionalGeneration.from_pretrained(folder, local_files_only=True, dtype=dtype).to(
            device
        )
        model.eval()
        tokenizer = AutoTokenizer.from_pretrained(folder, local_files_only=True)
    scorer = Blip2Scorer(
        spec=spec,
        weights_sha256=sha256_weights(folder),
        device=device,
        preprocess=from_hf_config(_read_preprocessor(folder, spec)),
        random_weights=random_weights,
        description=description or f"BLIP-2 from {repo_or_dir}",
        backend_info={
            "backend": "transformers-blip2",
            "max_new_tokens": MAX_NEW_TOKENS,
            "decode": "greedy",
            "prompt": Blip2Scorer.prompt_format,
            "dtype": str(dtype),
        },
    )
    scorer.model, scorer.tokenizer = model, tokenizer
    # the answer follows "Answer:", so the word comes with its leading space in BPE vocabularies
    scorer.yes_id, scorer.no_id = _first_token(tokenizer, " yes"), _first_token(tokenizer, " no")
    scorer.image_batch, scorer.pair_batch = (4, 16) if device == "cpu" else (16, 64)
    return scorer


def load_blip_spec(spec: ModelSpec, device: str | None = None) -> BlipVQAScorer:
    """The registry's loader: `hf-vqa:REPO_OR_DIR` (a ModelSpec) → scorer."""
    return load_blip(str(spec), spec.target, device=device)


def load_blip2_spec(spec: ModelSpec, device: str | None = None) -> Blip2Scorer:
    """The registry's loader: `hf-blip2:REPO_OR_DIR` (a ModelSpec) → scorer."""
    return load_blip2(str(spec), spec.target, device=device)
