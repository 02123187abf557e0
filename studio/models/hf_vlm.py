"""transformers image-text-to-text chat models as yes/no VQA: SmolVLM (Idefics3) and Qwen2-VL.

`hf-vlm:REPO_OR_DIR` loads any such folder (HuggingFaceTB/SmolVLM-256M-Instruct, SmolVLM-500M-Instruct,
Qwen/Qwen2-VL-2B-Instruct). As for BLIP, the vision side (tower + connector) runs once per image copy in
`encode_images`; `answer` puts those features in place of the image tokens of each question's chat prompt and
decodes greedily with the library's own `generate` (its `mm_encoder_outputs` argument takes pre-encoded images).

Pixels: one fixed square per model, no tiling, so every copy gives the same number of image tokens and tuning and
the robot see the same thing — SmolVLM: its `max_image_size` (512 for the Instruct models) squashed, with image
splitting off (the cheap mode a robot runs); Qwen2-VL: 448×448 (256 visual tokens), within its min/max pixels.

P(yes) is read at the first generated token: softmax over the union of a defined set of yes tokens and no tokens
(YES_WORDS / NO_WORDS, with and without a leading space, where the tokenizer has them as single tokens), the yes
mass over the whole. The token ids are part of the cache identity.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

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
from studio.models.preprocess import ImagePreprocess
from studio.models.weights import locate_hf, sha256_weights

MAX_NEW_TOKENS = 8
YES_WORDS = ("yes", "Yes", "YES")
NO_WORDS = ("no", "No", "NO")
QWEN_SIDE = 448  # 32×32 patches of 14, merged 2×2: 256 image tokens
#: written into a folder by studio.models.tiny_vlm: the scorer then says its weights are random
TINY_MARKER = "STUDIO_TINY_MODEL.txt"
FAMILIES = ("idefics3", "qwen2_vl")


def answer_token_ids(tokenizer) -> tuple[list[int], list[int]]:
    """The single-token spellings of YES_WORDS and NO_WORDS (bare and after a space) in this vocabulary."""

    def ids_for(words: Sequence[str]) -> list[int]:
        out: list[int] = []
        for word in words:
            for variant in (word, " " + word):
                ids = tokenizer(variant, add_special_tokens=False)["input_ids"]
                if len(ids) == 1 and tokenizer.decode(ids).strip() == word and ids[0] not in out:
                    out.append(int(ids[0]))
        return out

    yes, no = ids_for(YES_WORDS), ids_for(NO_WORDS)
    if not yes or not no:
        raise ValueError(
            f"the tokenizer has no single token for {'yes' if not yes else 'no'} "
            f"({', '.join(YES_WORDS if not yes else NO_WORDS)}): P(yes) cannot be read at the first token"
        )
    if set(yes) & set(no):
        raise ValueError("the tokenizer maps a yes word and a no word to the same token")
    return yes, no


def p_yes_from_logits(logits, yes_ids: Sequence[int], no_ids: Sequence[int]) -> np.ndarray:
    """(b, vocab) first-step logits → (b,) yes mass over yes ∪ no tokens."""
    import torch

    lg = logits.float()
    yes = torch.logsumexp(lg[:, list(yes_ids)], dim=-1)
    no = torch.logsumexp(lg[:, list(no_ids)], dim=-1)
    return torch.sigmoid(yes - no).cpu().numpy()


def _mean_std(ip) -> tuple[tuple[float, ...], tuple[float, ...]]:
    mean = ip.image_mean if getattr(ip, "do_normalize", True) else [0.0, 0.0, 0.0]
    std = ip.image_std if getattr(ip, "do_normalize", True) else [1.0, 1.0, 1.0]
    mean = [mean] * 3 if isinstance(mean, (int, float)) else mean
    std = [std] * 3 if isinstance(std, (int, float)) else std
    return tuple(float(x) for x in mean), tuple(float(x) for x in std)


def _get(obj: Any, key: str, default: Any = None) -> Any:
    return obj.get(key, default) if isinstance(obj, dict) else getattr(obj, key, default)


def qwen_side(ip) -> int:
    """QWEN_SIDE, moved onto the patch×merge grid and into the processor's [min_pixels, max_pixels]."""
    factor = int(ip.patch_size) * int(ip.merge_size)
    size = getattr(ip, "size", None)
    lo = _get(size, "shortest_edge") or getattr(ip, "min_pixels", None) or factor * factor
    hi = _get(size, "longest_edge") or getattr(ip, "max_pixels", None) or QWEN_SIDE * QWEN_SIDE
    side = min(QWEN_SIDE, int(math.isqrt(int(hi)))) // factor * factor
    while side * side < int(lo):
        side += factor
    return max(side, factor)


class HFVLMScorer(VQAScorer):
    """A chat VLM answering yes/no: vision once per copy, then greedy decoding per (copy, question) batch."""

    model = None
    processor = None
    family: str = ""
    image_batch: int = 4
    pair_batch: int = 8

    # -- the vision side --------------------------------------------------------------------------------------
    def vision_module(self):
        """The vision tower whose calls the tests count."""
        m = self.model.model
        return m.vision_model if self.family == "idefics3" else m.visual

    @torch_inference
    def encode_images(self, images: Sequence[np.ndarray]) -> VisionFeatures:
        import torch

        imgs = as_float_images(images)
        parts = []
        for a, b in chunks(len(imgs), self.image_batch):
            x = self.preprocess.batch(imgs[a:b]).to(self.device, self.model.dtype)
            parts.append(self._vision(x))
        if not parts:
            raise ValueError("no images to encode")
        return VisionFeatures(torch.cat(parts), owner=self.cache_identity())

    @torch_inference
    def encode_inputs(self, inputs) -> VisionFeatures:
        """Model inputs (n, 3, H, W), already preprocessed (a resize-first order) → features."""
        import torch

        inputs = as_input_tensor(inputs)
        parts = []
        for a, b in chunks(0 if inputs is None else len(inputs), self.image_batch):
            parts.append(self._vision(inputs[a:b].to(self.device, self.model.dtype)))
        if not parts:
            raise ValueError("no images to encode")
        return VisionFeatures(torch.cat(parts), owner=self.cache_identity())

    def _vision(self, x):
        """(b, 3, H, W) normalised pixels → (b, image tokens, hidden), what replaces the image tokens."""
        import torch

        m = self.model.model
        if self.family == "idefics3":
            # the tower and connector directly: get_image_features would drop an all-zero (mid-grey) image
            p = m.config.vision_config.patch_size
            mask = torch.ones(
                (x.shape[0], x.shape[2] // p, x.shape[3] // p), dtype=torch.bool, device=x.device
            )
            hidden = m.vision_model(
                pixel_values=x, patch_attention_mask=mask, return_dict=True
            ).last_hidden_state
            return m.connector(hidden)
        pixels, grid = self._qwen_patches(x)
        out = m.get_image_features(pixels, grid, return_dict=True).pooler_output
        return torch.stack(list(out))

    def _qwen_patches(self, x):
        """Qwen2-VL's flattened patch layout (as Qwen2VLImageProcessor builds it), for a batch of one size."""
        import torch

        ip = self.processor.image_processor
        t, p, mrg = int(ip.temporal_patch_size), int(ip.patch_size), int(ip.merge_size)
        b, c, h, w = x.shape
        gh, gw = h // p, w // p
        frames = x[:, None].expand(b, t, c, h, w)  # one still image repeated over the temporal patch
        patches = frames.reshape(b, 1, t, c, gh // mrg, mrg, p, gw // mrg, mrg, p)
        patches = patches.permute(0, 1, 4, 7, 5, 8, 3, 2, 6, 9)
        flat = patches.reshape(b * gh * gw, c * t * p * p)
        grid = torch.tensor([[1, gh, gw]] * b, dtype=torch.long, device=x.device)
        return flat, grid

    # -- the language side ------------------------------------------------------------------------------------
    def prompt_inputs(self, question: str) -> dict:
        """The chat prompt of one question with its image tokens, as the model's own processor expands them."""
        hit = self._prompts.get(question)
        if hit is None:
            from PIL import Image

            messages = [{"role": "user", "content": [{"type": "image"}, {"type": "text", "text": question}]}]
            text = self.processor.apply_chat_template(messages, add_generation_prompt=True, tokenize=False)
            blank = Image.new("RGB", (self.preprocess.width, self.preprocess.height))
            enc = self.processor(text=[text], images=[blank], return_tensors="pt")
            hit = {"input_ids": enc["input_ids"][0].tolist()}
            if "mm_token_type_ids" in enc:
                hit["mm_token_type_ids"] = enc["mm_token_type_ids"][0].tolist()
            self._prompts[question] = hit
        return hit

    @property
    def text_context(self) -> int | None:
        """None: no check. These chat models read thousands of tokens (SmolVLM 8k, Qwen2-VL 32k) while a prompt is
        its image tokens (at most a few hundred) plus a question that recognizer validation caps at 1000
        characters, so no question can reach the limit."""
        return None

    def text_tokens(self, texts: Sequence[str]) -> list[int]:
        """The whole chat prompt per question, image tokens included, as answer() feeds it."""
        return [len(self.prompt_inputs(q)["input_ids"]) for q in texts]

    @torch_inference
    def answer(self, features: VisionFeatures, questions: Sequence[str]) -> list[list[Answer]]:
        import torch

        self._check_features(features)
        n_img, n_q = len(features), len(questions)
        out: list[list[Answer | None]] = [[None] * n_q for _ in range(n_img)]
        prompts = [self.prompt_inputs(q) for q in questions]
        n_tok = int(features.tensor.shape[1])
        image_id = int(self.model.config.image_token_id)
        groups: dict[int, list[int]] = {}
        for j, pr in enumerate(prompts):
            found = pr["input_ids"].count(image_id)
            if found != n_tok:
                raise ValueError(
                    f"model '{self.spec}': the prompt has {found} image tokens but the vision side gives {n_tok}; "
                    "the processor's image settings do not match the model"
                )
            groups.setdefault(len(pr["input_ids"]), []).append(j)
        for js in groups.values():  # one token length per batch: nothing is padded
            ids = torch.tensor([prompts[j]["input_ids"] for j in js], dtype=torch.long, device=self.device)
            types = None
            if "mm_token_type_ids" in prompts[js[0]]:
                types = torch.tensor([prompts[j]["mm_token_type_ids"] for j in js], device=self.device)
            g = len(js)
            for a, b in chunks(n_img * g, self.pair_batch):  # pair p is (copy p // g, question js[p % g])
                idx = torch.arange(a, b, device=self.device)
                texts, probs = self._run_pairs(
                    features.tensor[idx // g], ids[idx % g], None if types is None else types[idx % g]
                )
                for p, text, prob in zip(range(a, b), texts, probs, strict=True):
                    out[p // g][js[p % g]] = Answer(text.strip(), parse_answer(text), float(prob))
        return out  # type: ignore[return-value]

    def _run_pairs(self, vis, ids, types):
        from transformers.modeling_outputs import BaseModelOutputWithPooling

        kwargs: dict[str, Any] = {
            "input_ids": ids,
            "attention_mask": ids.new_ones(ids.shape),
            "mm_encoder_outputs": {"image": BaseModelOutputWithPooling(pooler_output=list(vis))},
        }
        if self.family == "qwen2_vl":
            ip = self.processor.image_processor
            side = self.preprocess.height // int(ip.patch_size)
            kwargs["image_grid_thw"] = ids.new_tensor([[1, side, side]] * ids.shape[0])
            kwargs["mm_token_type_ids"] = types
        out = self.model.generate(
            **kwargs,
            max_new_tokens=MAX_NEW_TOKENS,
            do_sample=False,
            num_beams=1,
            output_logits=True,
            return_dict_in_generate=True,
            pad_token_id=self.pad_id,
        )
        texts = self.processor.tokenizer.batch_decode(
            out.sequences[:, ids.shape[1] :], skip_special_tokens=True
        )
        return texts, p_yes_from_logits(out.logits[0], self.yes_ids, self.no_ids)


def _preprocess_for(family: str, ip) -> ImagePreprocess:
    mean, std = _mean_std(ip)
    if family == "idefics3":
        side = int(_get(ip.max_image_size, "longest_edge"))
        interp = "bicubic"  # Idefics3 resizes with LANCZOS, which only PIL has; bicubic is torch's closest
    else:
        side = qwen_side(ip)
        interp = "bicubic"
    return ImagePreprocess(
        height=side, width=side, resize_mode="squash", mean=mean, std=std, interpolation=interp
    )


def load(
    spec: str,
    repo_or_dir: str,
    *,
    device: str | None = None,
    random_weights: bool | None = None,
    description: str = "",
) -> HFVLMScorer:
    """An hf-vlm scorer from a transformers image-text-to-text folder (or a hub repo id found on this machine)."""
    import torch
    from transformers import AutoConfig, AutoModelForImageTextToText, AutoProcessor

    folder = locate_hf(spec, repo_or_dir, "transformers image-text-to-text model (SmolVLM, Qwen2-VL)")
    device = pick_device(device)
    with quiet_transformers(), loading(spec, folder):
        config = AutoConfig.from_pretrained(folder, local_files_only=True)
        family = config.model_type
        if family not in FAMILIES:
            raise ValueError(
                f"model_type {family!r} is not one hf-vlm knows ({', '.join(FAMILIES)}: SmolVLM, Qwen2-VL)"
            )
        dtype = torch.bfloat16 if device.startswith("cuda") else torch.float32
        model = AutoModelForImageTextToText.from_pretrained(folder, local_files_only=True, dtype=dtype)
        model = model.to(device).eval()
        processor = AutoProcessor.from_pretrained(folder, local_files_only=True)
    if getattr(processor, "chat_template", None) is None:
        raise ValueError(f"model '{spec}': {folder} has no chat template (chat_template.jinja or .json)")
    ip = processor.image_processor
    if family == "idefics3":
        ip.do_image_splitting = False  # one global view per copy: a fixed number of image tokens
    preprocess = _preprocess_for(family, ip)
    tokenizer = processor.tokenizer
    yes_ids, no_ids = answer_token_ids(tokenizer)
    if random_weights is None:
        random_weights = (Path(folder) / TINY_MARKER).is_file()
    scorer = HFVLMScorer(
        spec=spec,
        weights_sha256=sha256_weights(folder),
        device=device,
        preprocess=preprocess,
        random_weights=random_weights,
        description=description or f"{family} chat VLM from {repo_or_dir}, yes/no by P(yes)",
        backend_info={
            "backend": f"transformers-vlm-{family}",
            "max_new_tokens": MAX_NEW_TOKENS,
            "decode": "greedy",
            "yes_ids": yes_ids,
            "no_ids": no_ids,
            "dtype": str(dtype),
            "chat_template_sha256": hashlib.sha256(str(processor.chat_template).encode()).hexdigest()[:16],
        },
    )
    scorer.model, scorer.processor, scorer.family = model, processor, family
    scorer.yes_ids, scorer.no_ids = yes_ids, no_ids
    pad = tokenizer.pad_token_id
    scorer.pad_id = int(pad if pad is not None else (tokenizer.eos_token_id or 0))
    scorer._prompts = {}
    scorer.image_batch, scorer.pair_batch = (4, 8) if device == "cpu" else (16, 64)
    return scorer


# ---------------------------------------------------------------------------------------------- registry hooks


def load_spec(spec, device: str | None = None) -> HFVLMScorer:
    """The registry's loader: `hf-vlm:REPO_OR_DIR` (a ModelSpec) → scorer."""
    return load(str(spec), spec.target, device=device)
