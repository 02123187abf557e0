"""open_clip image-text models (CLIP ViT-B/32, and ViT-H/14 for ImageBind's image and text towers).

Loading always goes through `open_clip.create_model(arch, pretrained=<local checkpoint file>)`: weights are found
on disk first (studio.models.weights), so open_clip never reaches for the network. A custom architecture is
registered from an `<arch>.json` config lying next to the checkpoint; the tiny test model uses exactly this path.

The model is built with its random initialisation skipped (`skipped_random_init`): the checkpoint overwrites every
parameter and persistent buffer anyway (open_clip loads it with strict=True), and the samplers were most of a
robot's start-up (PE-Core-B-16: 4.8 → 1.0 s, `python -m studio.bench.load`). Non-persistent buffers (attention
masks, RoPE tables) are computed by the constructors as before, since only the random samplers are skipped.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path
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
    torch_inference,
)
from studio.models.gpu import autocast_for, measure_memory_batch, precision_info, tower_batch
from studio.models.preprocess import from_openclip_cfg
from studio.models.weights import locate_openclip, sha256_weights

if TYPE_CHECKING:
    from studio.models.registry import ModelSpec


class OpenClipScorer(ITRScorer):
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
        with autocast_for(self.device):  # CUDA: fp16; the CPU runs fp32 as always
            for a, b in chunks(0 if x is None else len(x), size):
                out.append(l2_normalise(self.model.encode_image(x[a:b].to(self.device))).cpu().numpy())
        return _stack(out, self.model)

    def _text_tokenizer(self):
        if self.tokenizer is None:
            self.tokenizer = _tokenizer(self.spec, self.backend_info["arch"])
        return self.tokenizer

    @property
    def text_context(self) -> int | None:
        """The tokenizer's context_length (what it truncates to): 77 for CLIP, 64 for SigLIP, 32 for tiny:itr."""
        n = getattr(self._text_tokenizer(), "context_length", None)
        return int(n) if n else None

    def text_tokens(self, texts: Sequence[str]) -> list[int]:
        tok = self._text_tokenizer()
        return [len(tok.encode(t, add_special_tokens=True)) for t in texts]

    @torch_inference
    def embed_texts(self, texts: Sequence[str]) -> np.ndarray:
        texts = list(texts)
        self._text_tokenizer()
        out = []
        for a, b in chunks(len(texts), 64):
            tokens = self.tokenizer(texts[a:b]).to(self.device)
            out.append(l2_normalise(self.model.encode_text(tokens)).cpu().numpy())
        return _stack(out, self.model)


def _stack(parts: list[np.ndarray], model) -> np.ndarray:
    if parts:
        return np.ascontiguousarray(np.concatenate(parts), dtype=np.float32)
    dim = int(getattr(model, "text_projection", None).shape[1]) if hasattr(model, "text_projection") else 0
    return np.zeros((0, dim), np.float32)


def _tokenizer(spec: str, arch: str):
    """open_clip's tokenizer for `arch`; one that must come from the Hugging Face Hub and is not cached here is a
    MissingWeightsError that says so (SigLIP's), not a network traceback."""
    import open_clip

    repo = (open_clip.get_model_config(arch) or {}).get("text_cfg", {}).get("hf_tokenizer_name", "")
    if repo:
        from studio.models.weights import _check_network, _hf_cached_file, download_allowed, hf_cache_dir

        if download_allowed() and not _hf_cached_file(repo, "tokenizer_config.json"):
            _check_network(  # offline, transformers would retry the hub for most of a minute
                spec,
                f"the tokenizer of open_clip {arch}, from the Hugging Face Hub",
                [f"the Hugging Face cache {hf_cache_dir()}: {repo}"],
                [f"fill the cache on a machine with internet: huggingface-cli download {repo}"],
            )
    try:
        return open_clip.get_tokenizer(arch)
    except OSError as err:
        from studio.models.weights import DOWNLOAD_HINT, MissingWeightsError, hf_cache_dir

        repo = (open_clip.get_model_config(arch) or {}).get("text_cfg", {}).get("hf_tokenizer_name", arch)
        raise MissingWeightsError(
            spec,
            f"the tokenizer of open_clip {arch}, from the Hugging Face Hub",
            [f"the Hugging Face cache {hf_cache_dir()}: {repo}"],
            [f"fill the cache on a machine with internet: huggingface-cli download {repo}", DOWNLOAD_HINT],
            cause=str(err).splitlines()[0],
        ) from err


#: names of the in-place random samplers (Tensor methods) and of the torch.nn.init functions that dispatch to a
#: torch function mode; every other op (fill_, zero_, arange, triu_ …: what non-persistent buffers are made of) runs
_SAMPLER_METHODS = (
    "uniform_",
    "normal_",
    "bernoulli_",
    "cauchy_",
    "exponential_",
    "geometric_",
    "log_normal_",
    "random_",
)
_INIT_FUNCTIONS = ("uniform_", "normal_", "kaiming_uniform_")


@contextlib.contextmanager
def skipped_random_init() -> Iterator[None]:
    """Within this block, in this thread, random initialisation is a no-op: a new parameter keeps torch.empty's
    memory instead of being sampled into (and torch.randn/rand give torch.empty's tensor). Only for a model whose
    every parameter and persistent buffer a strict load_state_dict overwrites right after (open_clip's checkpoint
    load is strict=True, so a checkpoint that misses a key still fails, before anyone sees the unset values).
    Everything else runs, so non-persistent buffers are computed as ever; tests/test_openclip_fastload.py checks
    every tensor of every listed architecture against open_clip's own path, bit for bit.

    It is a torch function mode, not a patch of torch.nn.init: torch keeps the mode stack per thread, so another
    thread that samples meanwhile (a GA worker, a second model's slow load) is untouched, and modules that bound
    an initialiser at import (`from timm.layers import trunc_normal_`) are caught too, at the Tensor sampler they
    end in. The global RNG is not advanced, which nothing after a checkpoint load relies on."""
    import torch
    from torch.overrides import TorchFunctionMode

    skip = {getattr(torch.Tensor, name) for name in _SAMPLER_METHODS}
    skip |= {getattr(torch.nn.init, name) for name in _INIT_FUNCTIONS}
    # random factories (`scale * torch.randn(width)`: open_clip's embeddings) → the same tensor, unset
    empty = {torch.randn, torch.rand}
    empty_like = {torch.randn_like, torch.rand_like}

    class _SkipSampling(TorchFunctionMode):
        def __torch_function__(self, func, types, args=(), kwargs=None):
            kwargs = kwargs or {}
            if func in skip:
                return args[0] if args else kwargs["tensor"]
            if func in empty:
                kwargs.pop("generator", None)
                return torch.empty(*args, **kwargs)
            if func in empty_like:
                kwargs.pop("generator", None)
                return torch.empty_like(*args, **kwargs)
            return func(*args, **kwargs)

    with _SkipSampling():
        yield


def _register_config_beside(checkpoint: Path, arch: str) -> None:
    import open_clip

    config = checkpoint.parent / f"{arch}.json"
    if config.is_file() and arch not in open_clip.list_models():
        open_clip.add_model_config(config)


def load(
    spec: str,
    arch: str,
    pretrained: str,
    *,
    device: str | None = None,
    random_weights: bool = False,
    description: str = "",
    preprocess_tag: str | None = None,
    skip_init: bool = True,
) -> OpenClipScorer:
    """An ITR scorer for open_clip `arch` with weights from a pretrained tag or a checkpoint file.

    preprocess_tag: for a checkpoint file, the pretrained tag whose preprocessing (mean, std, resize) and
    quick_gelu to use, as a file of that tag's weights needs (the random-weight builds of studio.models.random_arch).
    MobileCLIP models are re-parameterised after loading (timm's reparameterize_model), as they are deployed.
    The tokenizer is made on the first embed_texts: a robot only embeds images, and SigLIP's comes from the Hub.
    skip_init: build without open_clip's random initialisation (`skipped_random_init`; the same model bit for bit,
    seconds sooner); False is open_clip's own path, kept for the tests and the bench that compare the two. A
    big_vision .npz checkpoint (not loaded strictly) always takes open_clip's own path.
    """
    checkpoint = locate_openclip(
        spec, arch, pretrained
    )  # first: missing weights fail before torch is imported
    import open_clip

    _register_config_beside(checkpoint, arch)
    if arch not in open_clip.list_models():
        raise ValueError(
            f"model '{spec}': open_clip has no architecture '{arch}' (put a {arch}.json config beside the "
            f"weights, or pick one of open_clip.list_models(), e.g. ViT-B-32, ViT-H-14)"
        )
    device = pick_device(device)
    from open_clip.pretrained import get_pretrained_cfg

    tag_cfg = get_pretrained_cfg(arch, pretrained) if "/" not in pretrained else {}
    if preprocess_tag:
        tag_cfg = get_pretrained_cfg(arch, preprocess_tag)
    fast = skip_init and checkpoint.suffix not in (".npz", ".npy")
    with loading(spec, checkpoint), skipped_random_init() if fast else contextlib.nullcontext():
        model = open_clip.create_model(
            arch,
            pretrained=str(checkpoint),
            device=device,
            force_quick_gelu=bool(tag_cfg.get("quick_gelu", False)),
            force_preprocess_cfg={
                k: tag_cfg[k] for k in ("mean", "std", "interpolation", "resize_mode") if k in tag_cfg
            },
        )
    model.eval()
    reparameterized = arch.startswith("MobileCLIP")
    if reparameterized:  # fuse the train-time branches into single convolutions: what a deployment runs
        from timm.utils.model import reparameterize_model

        model = reparameterize_model(model, inplace=True)
    scorer = OpenClipScorer(
        spec=spec,
        weights_sha256=sha256_weights(checkpoint),
        device=device,
        preprocess=from_openclip_cfg(dict(model.visual.preprocess_cfg)),
        random_weights=random_weights,
        description=description or f"open_clip {arch} ({pretrained})",
        backend_info={
            "backend": "open_clip",
            "arch": arch,
            "quick_gelu": bool(tag_cfg.get("quick_gelu", False)),
            **({"reparameterized": True} if reparameterized else {}),
            **precision_info(device),  # CUDA: fp16 autocast, its own cache entries
        },
    )
    scorer.model = model
    scorer.batch_size = 16 if device == "cpu" else 64
    measure_memory_batch(scorer, model.encode_image)  # CUDA only: the batch from free memory
    return scorer


# ---------------------------------------------------------------------------------------------- registry hooks


def load_spec(spec: ModelSpec, device: str | None = None) -> OpenClipScorer:
    """The registry's loader: `openclip:ARCH/PRETRAINED` (a ModelSpec) → scorer."""
    arch, _, pretrained = spec.target.partition("/")
    return load(str(spec), arch, pretrained, device=device)


def find_weights(spec: ModelSpec) -> str:
    """The registry's locator: the checkpoint on disk (never the network, never open_clip for listed tags)."""
    arch, _, pretrained = spec.target.partition("/")
    return str(locate_openclip(str(spec), arch, pretrained, download=False))
