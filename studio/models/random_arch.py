"""Real open_clip architectures with random weights: the cost of a modern small ITR model, measured on this
machine, and the whole pipeline (score, tune, export, predict) run on it, with no pretrained weights here.

`openclip-random:ARCH/TAG` builds ARCH with a fixed seed (open_clip's own initialisation), saves it once to
<cache root>/random/ARCH-TAG-s0/open_clip_model.safetensors and loads it back through the checkpoint path real
weights take (`openclip:ARCH//that/file`, with TAG's preprocessing and, for MobileCLIP, re-parameterised), so its
cost and its plumbing are those of `openclip:ARCH/TAG`. Its scores mean nothing: everything that shows them says
so (scorer.random_weights). Full-size files are large (PE-Core-B-16: 1.8 GB) and built on first use only.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from studio.atomic import write_bytes_atomic
from studio.models.base import RANDOM_WEIGHTS_NOTE
from studio.models.weights import cache_root

if TYPE_CHECKING:
    from studio.models.registry import ModelSpec

VERSION = 1
DEFAULT_SEED = 0


def check_target(target: str) -> str | None:
    """Why an openclip-random target is malformed, or None (the architecture itself is checked on load)."""
    arch, sep, tag = target.partition("/")
    if not sep or not arch or not tag or "/" in tag:
        return "openclip-random needs ARCH/TAG, e.g. openclip-random:MobileCLIP2-S0/dfndr2b"
    return None


def weights_file(arch: str, tag: str, seed: int = DEFAULT_SEED) -> Path:
    return cache_root() / "random" / f"{arch}-{tag}-v{VERSION}-s{seed}" / "open_clip_model.safetensors"


def build(arch: str, tag: str, seed: int = DEFAULT_SEED) -> Path:
    """The checkpoint file of ARCH with random weights (built and written atomically on first use)."""
    path = weights_file(arch, tag, seed)
    if path.is_file():
        return path
    import open_clip
    from safetensors.torch import save

    from studio.models.tiny import _seeded

    if arch not in open_clip.list_models():
        raise ValueError(f"open_clip has no architecture {arch!r} (open_clip.list_models() lists them)")
    if tag not in open_clip.list_pretrained_tags_by_model(arch):
        raise ValueError(
            f"open_clip knows no pretrained tag {tag!r} for {arch} (it has "
            f"{', '.join(open_clip.list_pretrained_tags_by_model(arch)) or 'none'}); the tag decides the preprocessing"
        )
    with _seeded(seed):
        model = open_clip.create_model(arch, pretrained=None)
    state = {k: v.detach().contiguous().clone() for k, v in model.state_dict().items()}  # no shared storage
    del model
    write_bytes_atomic(path, save(state))
    return path


def load_spec(spec: ModelSpec, device: str | None = None):
    """The registry's loader: build (once) and load through the open_clip checkpoint-file path."""
    from studio.models import openclip_backend

    arch, _, tag = spec.target.partition("/")
    return openclip_backend.load(
        str(spec),
        arch,
        str(build(arch, tag)),
        device=device,
        random_weights=True,
        description=f"open_clip {arch} (the {tag} architecture and preprocessing), {RANDOM_WEIGHTS_NOTE}",
        preprocess_tag=tag,
    )


def find_weights(spec: ModelSpec) -> str:
    """The registry's locator: always available (built on first use)."""
    arch, _, tag = spec.target.partition("/")
    path = weights_file(arch, tag)
    where = str(path) if path.is_file() else f"built into {path.parent} on first use"
    return f"{where}; random weights of the real architecture: its scores mean nothing"
