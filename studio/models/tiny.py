"""Tiny real-architecture models with random weights, built from a seed: the tests' and benchmarks' stand-ins.

No pretrained weights can be downloaded here, so `tiny:itr` (an open_clip CLIP) and `tiny:vqa` (a transformers
BLIP VQA) are built once into <cache root>/tiny/ and then loaded back through exactly the path real weights take:
`openclip:ARCH/<checkpoint file>` and `hf-vqa:<folder>`. Their outputs mean nothing; everything that shows them
says so (scorer.random_weights).
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

from studio.atomic import write_bytes_atomic, write_text_atomic
from studio.models.base import RANDOM_WEIGHTS_NOTE, ModelLoadError, quiet_transformers
from studio.models.weights import cache_root

if TYPE_CHECKING:
    from studio.models.registry import ModelSpec

#: bump when a config below changes, so an old build is never loaded as the new one
VERSION = 1
DEFAULT_SEED = 0

ITR_CONFIG = {
    "embed_dim": 16,
    "vision_cfg": {"image_size": 32, "layers": 2, "width": 32, "head_width": 16, "patch_size": 8},
    "text_cfg": {"context_length": 32, "vocab_size": 49408, "width": 32, "heads": 2, "layers": 2},
}

# Few words, so a random decoder often lands on "yes" or "no" and the whole VQA path runs for real.
VQA_WORDS = [
    "yes",
    "no",
    "is",
    "it",
    "the",
    "a",
    "this",
    "that",
    "door",
    "open",
    "closed",
    "on",
    "off",
    "light",
]
VQA_WORDS += ["does", "image", "look", "like", "photo", "of", "?", ".", ","]
SPECIAL = ["[PAD]", "[UNK]", "[CLS]", "[SEP]", "[MASK]", "[DEC]"]
# transformers' default init (std 0.02) makes every answer the same whatever the image or question; a wider init
# makes answers vary, and a bias on the decoder's yes/no/[SEP] logits makes about half of them yes or no.
INIT_STD = 0.5
ANSWER_BIAS = 6.0


def tiny_dir() -> Path:
    return cache_root() / "tiny"


def itr_arch() -> str:
    return f"studio-tiny-clip-v{VERSION}"


def build_itr(seed: int = DEFAULT_SEED) -> Path:
    """The checkpoint file of tiny:itr (built on first use); its config `<arch>.json` lies beside it."""
    folder = tiny_dir() / f"itr-v{VERSION}-s{seed}"
    arch = itr_arch()
    weights = folder / "open_clip_model.safetensors"
    config = folder / f"{arch}.json"
    if weights.is_file() and config.is_file():
        return weights
    import open_clip
    from safetensors.torch import save

    with _disk_errors(config):
        write_text_atomic(config, json.dumps(ITR_CONFIG, indent=2))
    if arch not in open_clip.list_models():
        open_clip.add_model_config(config)
    model = _reproducible(lambda: open_clip.create_model(arch, pretrained=None), seed)
    state = {k: v.contiguous() for k, v in model.state_dict().items()}
    with _disk_errors(weights):
        write_bytes_atomic(weights, save(state))
    return weights


class _disk_errors:
    """An OSError while writing a tiny model's file (a full disk) as ModelLoadError naming the file: the writes are
    atomic, so nothing partial is left, and what was built before stays."""

    def __init__(self, path: Path) -> None:
        self.path = path

    def __enter__(self) -> None:
        return None

    def __exit__(self, kind, err, tb) -> bool:
        if isinstance(err, OSError):
            raise ModelLoadError(
                f"{self.path}: the tiny model could not be written there ({err.strerror or err}; disk full?); "
                "nothing partial was kept: free some space and try again"
            ) from None
        return False


def build_vqa(seed: int = DEFAULT_SEED) -> Path:
    """The save_pretrained folder of tiny:vqa (built on first use, renamed into place whole)."""
    final = tiny_dir() / f"vqa-v{VERSION}-s{seed}"
    if (final / "config.json").is_file() and (final / "model.safetensors").is_file():
        return final
    from tokenizers import Tokenizer, models, normalizers, pre_tokenizers, processors
    from transformers import BlipConfig, BlipForQuestionAnswering, BlipImageProcessor, PreTrainedTokenizerFast

    vocab = {w: i for i, w in enumerate(SPECIAL + VQA_WORDS)}
    tok = Tokenizer(models.WordLevel(vocab, unk_token="[UNK]"))
    tok.normalizer = normalizers.Lowercase()
    tok.pre_tokenizer = pre_tokenizers.Sequence([pre_tokenizers.Whitespace()])
    tok.post_processor = processors.TemplateProcessing(
        single="[CLS] $A [SEP]", special_tokens=[("[CLS]", vocab["[CLS]"]), ("[SEP]", vocab["[SEP]"])]
    )
    tokenizer = PreTrainedTokenizerFast(
        tokenizer_object=tok,
        unk_token="[UNK]",
        pad_token="[PAD]",
        cls_token="[CLS]",
        sep_token="[SEP]",
        mask_token="[MASK]",
        bos_token="[DEC]",
        model_max_length=32,
    )
    config = BlipConfig(
        vision_config={
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "image_size": 32,
            "patch_size": 8,
            "initializer_range": INIT_STD,
        },
        text_config={
            "vocab_size": len(vocab),
            "hidden_size": 32,
            "intermediate_size": 64,
            "num_hidden_layers": 1,
            "num_attention_heads": 2,
            "max_position_embeddings": 32,
            "bos_token_id": vocab["[DEC]"],
            "pad_token_id": vocab["[PAD]"],
            "sep_token_id": vocab["[SEP]"],
            "eos_token_id": vocab["[SEP]"],
            "initializer_range": INIT_STD,
        },
        projection_dim=16,
        image_text_hidden_size=16,
        initializer_range=INIT_STD,
    )
    model = _reproducible(lambda: BlipForQuestionAnswering(config).eval(), seed)
    import torch

    with torch.no_grad():  # the tilt that makes "yes" and "no" frequent answers (see ANSWER_BIAS)
        bias = model.text_decoder.cls.predictions.bias
        for word in ("yes", "no", "[SEP]"):
            bias[vocab[word]] += ANSWER_BIAS
    image_processor = BlipImageProcessor(size={"height": 32, "width": 32})
    with _disk_errors(final):
        tiny_dir().mkdir(parents=True, exist_ok=True)
        _write_vqa(final, model, tokenizer, image_processor, seed)
    return final


def _write_vqa(final: Path, model, tokenizer, image_processor, seed: int) -> None:
    """Save the tiny VQA model into a temporary folder beside `final`, then rename it into place whole."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.", dir=tiny_dir()))
    try:
        with quiet_transformers():
            model.save_pretrained(tmp)
        tokenizer.save_pretrained(tmp)
        image_processor.save_pretrained(tmp)
        (tmp / "STUDIO_TINY_MODEL.txt").write_text(
            f"tiny:vqa seed {seed}: random weights, built by studio.models.tiny. Its answers mean nothing.\n"
        )
        try:
            os.replace(tmp, final)
        except OSError:  # another process finished first: keep theirs
            if not (final / "config.json").is_file():
                raise
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


_BUILD_LOCK = threading.Lock()


def _reproducible(make: Callable[[], Any], seed: int, tries: int = 3) -> Any:
    """`make()` under the fixed seed, built twice and kept only when both builds are equal tensor for tensor.

    A tiny model's random initialisation IS its weights, and every golden file records their sha256. torch's RNG is
    one per process, so another thread sampling meanwhile (a second model loading in a job thread) would shift the
    draws and leave other weights in the cache for the rest of its life (seen once under the parallel suite: every
    golden refused on one worker). So: one build at a time in this process, each in a thread of its own (no torch
    function mode its caller may hold, such as openclip_backend.skipped_random_init), and a second build to compare
    — a tiny model takes a fraction of a second — retried while two builds differ."""
    import torch

    def build() -> Any:
        box: dict[str, Any] = {}

        def run() -> None:
            try:
                with _seeded(seed):
                    box["model"] = make()
            except BaseException as err:  # noqa: BLE001 - handed to the caller's thread as it is
                box["error"] = err

        worker = threading.Thread(target=run, name="studio-tiny-build")
        worker.start()
        worker.join()
        if "error" in box:
            raise box["error"]
        return box["model"]

    def state(model: Any) -> dict[str, Any]:
        return model.state_dict()

    with _BUILD_LOCK:
        last = build()
        for _ in range(tries):
            again = build()
            a, b = state(last), state(again)
            if a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a):
                return again
            last = again
    raise ModelLoadError(
        f"a tiny model built {tries + 1} times with seed {seed} came out different each time (something in this "
        "process keeps drawing from torch's random generator meanwhile); nothing was written"
    )


class _seeded:
    """Fixed torch RNG inside, the caller's RNG state restored after."""

    def __init__(self, seed: int):
        self.seed = seed

    def __enter__(self):
        import torch

        self.state = torch.random.get_rng_state()
        torch.manual_seed(self.seed)

    def __exit__(self, *exc):
        import torch

        torch.random.set_rng_state(self.state)
        return False


# ---------------------------------------------------------------------------------------------- registry hooks


def load_spec(spec: ModelSpec, device: str | None = None):
    """The registry's loader: tiny:itr through the open_clip file path, tiny:vqa through the BLIP folder path."""
    if spec.target == "itr":
        from studio.models import openclip_backend

        weights = build_itr()
        return openclip_backend.load(
            "tiny:itr",
            itr_arch(),
            str(weights),
            device=device,
            random_weights=True,
            description=f"tiny open_clip CLIP, {RANDOM_WEIGHTS_NOTE}",
        )
    from studio.models import hf_vqa

    return hf_vqa.load_blip(
        "tiny:vqa",
        str(build_vqa()),
        device=device,
        random_weights=True,
        description=f"tiny BLIP VQA, {RANDOM_WEIGHTS_NOTE}",
    )


def find_weights(spec: ModelSpec) -> str:
    """The registry's locator: tiny models are always available (built on first use)."""
    return f"built into {tiny_dir()} on first use; {RANDOM_WEIGHTS_NOTE}"
