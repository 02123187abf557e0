"""transformers CLIPModel image-text models (e.g. openai/clip-vit-base-patch32, the same weights as open_clip's
ViT-B-32/openai), loaded from a local folder only: the weights are found by studio.models.weights first."""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from studio.models.base import (
    ITRScorer,
    as_float_images,
    as_input_tensor,
    chunks,
    l2_normalise,
    loading,
    pick_device,
    quiet_transformers,
    torch_inference,
)
from studio.models.gpu import autocast_for, measure_memory_batch, precision_info, tower_batch
from studio.models.preprocess import from_hf_config
from studio.models.weights import locate_hf, sha256_weights

if TYPE_CHECKING:
    from studio.models.registry import ModelSpec


def _pooled(out):
    """get_*_features returns a tensor in transformers 4 and an output object (projected pooler_output) in 5."""
    return out if hasattr(out, "shape") else out.pooler_output


class HFClipScorer(ITRScorer):
    model = None
    tokenizer = None
    batch_size: int = 16

    @torch_inference
    def embed_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        imgs = as_float_images(images)
        return self.embed_inputs(self.preprocess.batch(imgs) if imgs else None)

    @torch_inference
    def embed_inputs(self, x) -> np.ndarray:
        """Model inputs (n, 3, H, W), already preprocessed (torch tensor or float32 array) → (n, d)."""
        x = as_input_tensor(x)
        out = []
        size = tower_batch(self)  # CUDA: from free memory (studio.models.gpu)
        with autocast_for(self.device):  # CUDA: fp16 (studio.models.gpu); the CPU runs fp32 as always
            for a, b in chunks(0 if x is None else len(x), size):
                xb = x[a:b].to(self.device, self.model.dtype)
                out.append(
                    l2_normalise(_pooled(self.model.get_image_features(pixel_values=xb))).cpu().numpy()
                )
        return self._stack(out)

    @property
    def text_context(self) -> int | None:
        """The text tower's position embeddings (77 for CLIP): embed_texts truncates there."""
        return int(self.model.config.text_config.max_position_embeddings)

    def text_tokens(self, texts: Sequence[str]) -> list[int]:
        return (
            [len(ids) for ids in self.tokenizer(list(texts), truncation=False, verbose=False)["input_ids"]]
            if texts
            else []
        )

    @torch_inference
    def embed_texts(self, texts: Sequence[str]) -> np.ndarray:
        texts = list(texts)
        out = []
        max_len = int(self.model.config.text_config.max_position_embeddings)
        for a, b in chunks(len(texts), 64):
            enc = self.tokenizer(
                texts[a:b], padding=True, truncation=True, max_length=max_len, return_tensors="pt"
            )
            feats = self.model.get_text_features(
                input_ids=enc["input_ids"].to(self.device),
                attention_mask=enc["attention_mask"].to(self.device),
            )
            out.append(l2_normalise(_pooled(feats)).cpu().numpy())
        return self._stack(out)

    def _stack(self, parts: list[np.ndarray]) -> np.ndarray:
        if parts:
            return np.ascontiguousarray(np.concatenate(parts), dtype=np.float32)
        return np.zeros((0, int(self.model.config.projection_dim)), np.float32)


def load(spec: str, repo_or_dir: str, *, device: str | None = None, description: str = "") -> HFClipScorer:
    from transformers import AutoTokenizer, CLIPModel

    folder = locate_hf(spec, repo_or_dir, "transformers CLIPModel")
    pre = folder / "preprocessor_config.json"
    if not pre.is_file():
        raise FileNotFoundError(f"model '{spec}': {pre} is missing (the image preprocessing settings)")
    device = pick_device(device)
    with quiet_transformers(), loading(spec, folder):
        model = CLIPModel.from_pretrained(folder, local_files_only=True).to(device).eval()
        tokenizer = AutoTokenizer.from_pretrained(folder, local_files_only=True)
    scorer = HFClipScorer(
        spec=spec,
        weights_sha256=sha256_weights(folder),
        device=device,
        preprocess=from_hf_config(json.loads(pre.read_text())),
        description=description or f"transformers CLIP from {repo_or_dir}",
        backend_info={"backend": "transformers-clip", **precision_info(device)},
    )
    scorer.model = model
    scorer.tokenizer = tokenizer
    scorer.batch_size = 16 if device == "cpu" else 64
    measure_memory_batch(scorer, lambda x: model.get_image_features(pixel_values=x.to(model.dtype)))
    return scorer


def load_spec(spec: ModelSpec, device: str | None = None) -> HFClipScorer:
    """The registry's loader: `hf-clip:REPO_OR_DIR` (a ModelSpec) → scorer."""
    return load(str(spec), spec.target, device=device)
