"""From a model spec to a scorer: one factory for every backend (in the spirit of open_clip's factory.py).

Spec forms:
    openclip:ARCH/PRETRAINED      open_clip architecture + pretrained tag, or a checkpoint path
                                  (openclip:ViT-B-32/openai, openclip:ViT-H-14/laion2b_s32b_b79k,
                                  openclip:ViT-B-32//abs/path/weights.safetensors)
    hf-clip:REPO_OR_DIR           transformers CLIPModel (openai/clip-vit-base-patch32 or a local folder)
    hf-vqa:REPO_OR_DIR            transformers BlipForQuestionAnswering (Salesforce/blip-vqa-base or a folder)
    hf-blip2:REPO_OR_DIR          transformers Blip2ForConditionalGeneration (Salesforce/blip2-opt-2.7b or a folder)
    tiny:itr, tiny:vqa            tiny random-weight models built from a seed (tests, benchmarks, demos)

Nothing here imports torch, open_clip or transformers until a scorer is created, and nothing imports diskcache,
deap, viser or tqdm at all: the robot's runtime imports this package.
"""

from __future__ import annotations

from dataclasses import dataclass

from studio.models.answers import implied_state, parse_answer
from studio.models.base import (
    RANDOM_WEIGHTS_NOTE,
    Answer,
    ITRScorer,
    ModelLoadError,
    Scorer,
    VisionFeatures,
    VQAScorer,
)
from studio.models.weights import MissingWeightsError, cache_root, models_dir

__all__ = [
    "Answer",
    "ITRScorer",
    "KnownSpec",
    "MissingWeightsError",
    "ModelLoadError",
    "ModelSpec",
    "RANDOM_WEIGHTS_NOTE",
    "Scorer",
    "SpecError",
    "VQAScorer",
    "VisionFeatures",
    "cache_root",
    "create_scorer",
    "implied_state",
    "known_specs",
    "models_dir",
    "parse_answer",
    "parse_spec",
]

SPEC_FORMS = [
    (
        "openclip:ARCH/PRETRAINED",
        "open_clip ITR model; PRETRAINED is a tag (openai, laion2b_s32b_b79k) or a file",
    ),
    ("hf-clip:REPO_OR_DIR", "transformers CLIPModel ITR model, hub repo id or local folder"),
    ("hf-vqa:REPO_OR_DIR", "transformers BLIP VQA model (BlipForQuestionAnswering), repo id or folder"),
    (
        "hf-blip2:REPO_OR_DIR",
        "transformers BLIP-2 VQA model (Blip2ForConditionalGeneration), repo id or folder",
    ),
    ("tiny:itr", "tiny open_clip model with random weights (tests only: its scores mean nothing)"),
    ("tiny:vqa", "tiny BLIP VQA model with random weights (tests only: its answers mean nothing)"),
]

BACKENDS = {"openclip": "itr", "hf-clip": "itr", "hf-vqa": "vqa", "hf-blip2": "vqa", "tiny": None}


class SpecError(ValueError):
    """A model spec that names no known form; the message lists the forms."""


@dataclass(frozen=True)
class ModelSpec:
    backend: str
    target: str
    kind: str  # "itr" or "vqa"

    def __str__(self) -> str:
        return f"{self.backend}:{self.target}"


def _spec_error(spec: str, why: str) -> SpecError:
    forms = "\n".join(f"  {form:<28} {what}" for form, what in SPEC_FORMS)
    return SpecError(f"unknown model spec {spec!r}: {why}. Known forms:\n{forms}")


def parse_spec(spec: str) -> ModelSpec:
    """Split and check a spec string without loading anything."""
    if not isinstance(spec, str) or ":" not in spec:
        raise _spec_error(str(spec), "expected BACKEND:TARGET")
    backend, target = spec.split(":", 1)
    backend = backend.strip().lower()
    target = target.strip()
    if backend not in BACKENDS:
        raise _spec_error(spec, f"no backend named {backend!r}")
    if not target:
        raise _spec_error(spec, "nothing after the colon")
    if backend == "tiny":
        if target not in ("itr", "vqa"):
            raise _spec_error(spec, "tiny models are tiny:itr and tiny:vqa")
        return ModelSpec(backend, target, target)
    if backend == "openclip":
        arch, sep, pretrained = target.partition("/")
        if not sep or not arch or not pretrained:
            raise _spec_error(spec, "openclip needs ARCH/PRETRAINED, e.g. openclip:ViT-B-32/openai")
    return ModelSpec(backend, target, BACKENDS[backend])


def create_scorer(spec: str, *, device: str | None = None) -> ITRScorer | VQAScorer:
    """Load the model a spec names (from disk, or downloaded when online) in eval mode.

    device: "cpu", "cuda", ...; None picks the GPU when there is one.
    Raises SpecError for a malformed spec, MissingWeightsError when the weights are not on this machine and
    ModelLoadError when they are but the library cannot load them.
    """
    ms = parse_spec(spec)
    if ms.backend == "tiny":
        from studio.models import tiny

        if ms.target == "itr":
            from studio.models import openclip_backend

            weights = tiny.build_itr()
            return openclip_backend.load(
                "tiny:itr",
                tiny.itr_arch(),
                str(weights),
                device=device,
                random_weights=True,
                description=f"tiny open_clip CLIP, {RANDOM_WEIGHTS_NOTE}",
            )
        from studio.models import hf_vqa

        folder = tiny.build_vqa()
        return hf_vqa.load_blip(
            "tiny:vqa",
            str(folder),
            device=device,
            random_weights=True,
            description=f"tiny BLIP VQA, {RANDOM_WEIGHTS_NOTE}",
        )
    if ms.backend == "openclip":
        from studio.models import openclip_backend

        arch, _, pretrained = ms.target.partition("/")
        return openclip_backend.load(spec, arch, pretrained, device=device)
    if ms.backend == "hf-clip":
        from studio.models import hf_clip

        return hf_clip.load(spec, ms.target, device=device)
    from studio.models import hf_vqa

    if ms.backend == "hf-vqa":
        return hf_vqa.load_blip(spec, ms.target, device=device)
    return hf_vqa.load_blip2(spec, ms.target, device=device)


@dataclass(frozen=True)
class KnownSpec:
    spec: str
    kind: str
    stands_for: str
    needs: str
    available: bool
    where: str  # the weights found, or why not


_CATALOGUE = [
    ("openclip:ViT-B-32/openai", "CLIP (paper)", "open_clip_torch; ~600 MB of weights"),
    (
        "openclip:ViT-H-14/laion2b_s32b_b79k",
        "ImageBind's image-text towers (paper)",
        "open_clip_torch; ~4 GB, a GPU",
    ),
    ("hf-clip:openai/clip-vit-base-patch32", "CLIP (paper), transformers weights", "transformers; ~600 MB"),
    ("hf-vqa:Salesforce/blip-vqa-base", "OFA's place (paper): BLIP VQA base", "transformers; ~1.5 GB"),
    ("hf-blip2:Salesforce/blip2-opt-2.7b", "BLIP-2 (paper)", "transformers; ~15 GB, a GPU"),
    ("tiny:itr", "nothing: random weights, for tests", "nothing (built on first use)"),
    ("tiny:vqa", "nothing: random weights, for tests", "nothing (built on first use)"),
]


def weights_status(spec: str) -> tuple[bool, str]:
    """Whether a spec's weights are on this machine, looking on disk only (never the network)."""
    from studio.models import weights

    ms = parse_spec(spec)
    if ms.backend == "tiny":
        return True, f"built into {weights.cache_root() / 'tiny'} on first use; {RANDOM_WEIGHTS_NOTE}"
    try:
        if ms.backend == "openclip":
            arch, _, pretrained = ms.target.partition("/")
            path = weights.locate_openclip(spec, arch, pretrained, download=False)
        else:
            path = weights.locate_hf(spec, ms.target, ms.backend, download=False)
    except MissingWeightsError as err:
        return False, "missing; looked for: " + "; ".join(err.looked_for)
    return True, str(path)


def known_specs() -> list[KnownSpec]:
    """The paper's counterparts and the tiny models, with whether their weights are here."""
    out = []
    for spec, stands_for, needs in _CATALOGUE:
        ok, where = weights_status(spec)
        out.append(KnownSpec(spec, parse_spec(spec).kind, stands_for, needs, ok, where))
    return out
