"""From a model spec to a scorer: one factory for every backend (in the spirit of open_clip's factory.py).

Every backend is ONE entry in `BACKENDS` below (see studio.models.registry.Backend for the fields): its spec
prefix, task kind, loader, weights locator, spec forms and the rows `studio models` lists. Adding a backend is
adding an entry here and writing its module with a `load_spec(spec, device)` and a `find_weights(spec)`, e.g.

    Backend(
        name="hf-vlm", kind="vqa",
        load="studio.models.hf_vlm:load_spec",      # (ModelSpec, device) -> VQAScorer; imported when first used
        locate="studio.models.weights:find_hf",     # (ModelSpec) -> str; disk only, raises MissingWeightsError
        requires=("torch", "transformers"),         # missing → MissingLibraryError naming the [torch] extra
        forms=(("hf-vlm:REPO_OR_DIR", "a transformers vision-language model, repo id or folder"),),
        known=(Known("hf-vlm:org/name", "what it stands for", "transformers; ~2 GB"),),
    )

An open_clip tag listed in `known` also needs its row in studio/models/openclip_tags.py (a test checks).

`studio models` prints the spec forms and the listed specs; the unknown-spec error lists the forms too.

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
    PromptTooLongError,
    Scorer,
    VisionFeatures,
    VQAScorer,
    check_text_context,
)
from studio.models.costs import COSTS
from studio.models.registry import Backend, Known, MissingLibraryError, ModelSpec, Registry, SpecError, call
from studio.models.weights import MissingWeightsError, cache_root, models_dir

__all__ = [
    "Answer",
    "BACKENDS",
    "Backend",
    "Known",
    "MissingLibraryError",
    "ITRScorer",
    "KnownSpec",
    "MissingWeightsError",
    "ModelLoadError",
    "ModelSpec",
    "PromptTooLongError",
    "RANDOM_WEIGHTS_NOTE",
    "Scorer",
    "SpecError",
    "VQAScorer",
    "VisionFeatures",
    "cache_root",
    "catalogue",
    "check_text_context",
    "create_scorer",
    "implied_state",
    "known_specs",
    "models_dir",
    "parse_answer",
    "parse_spec",
    "register",
    "spec_forms",
    "weights_status",
]


def _openclip_target(target: str) -> str | None:
    arch, sep, pretrained = target.partition("/")
    if not sep or not arch or not pretrained:
        return "openclip needs ARCH/PRETRAINED, e.g. openclip:ViT-B-32/openai"
    return None


def _onnx_target(target: str) -> str | None:
    return None if target.endswith(".onnx") else "onnx needs the path of a .onnx file, e.g. onnx:door.onnx"


_HF_FIND = "studio.models.weights:find_hf"  # any transformers folder: config.json + weights


def _random_target(target: str) -> str | None:
    arch, sep, tag = target.partition("/")
    if not sep or not arch or not tag or "/" in tag:
        return "openclip-random needs ARCH/TAG, e.g. openclip-random:MobileCLIP2-S0/dfndr2b"
    return None


#: Small modern ITR models of open_clip 4.x, beside the paper's (costs: studio.models.costs, `make bench`).
_SMALL_ITR = (
    Known("openclip:MobileCLIP2-S0/dfndr2b", "small modern ITR: MobileCLIP2-S0", "open_clip_torch; ~300 MB"),
    Known("openclip:MobileCLIP2-S2/dfndr2b", "small modern ITR: MobileCLIP2-S2", "open_clip_torch; ~400 MB"),
    Known("openclip:MobileCLIP2-B/dfndr2b", "small modern ITR: MobileCLIP2-B", "open_clip_torch; ~600 MB"),
    Known(
        "openclip:PE-Core-B-16/meta", "modern ITR: Perception Encoder Core B/16", "open_clip_torch; ~1.8 GB"
    ),
    Known(
        "openclip:EVA02-B-16/merged2b_s8b_b131k", "modern ITR: EVA02-CLIP B/16", "open_clip_torch; ~600 MB"
    ),
    Known(
        "openclip:ViT-B-16-SigLIP2/webli",
        "modern ITR: SigLIP2 B/16 (sigmoid head; E_ITR uses the cosine)",
        "open_clip_torch; ~1.5 GB, and its tokenizer from the Hub",
    ),
)

#: The backends, in the order `studio models` and the unknown-spec message list them. One entry per backend.
BACKENDS = Registry(
    [
        Backend(
            name="openclip",
            kind="itr",
            load="studio.models.openclip_backend:load_spec",
            locate="studio.models.openclip_backend:find_weights",
            check=_openclip_target,
            requires=("torch", "open_clip"),
            forms=(
                (
                    "openclip:ARCH/PRETRAINED",
                    "open_clip ITR model; PRETRAINED is a tag (openai, laion2b_s32b_b79k) or a file",
                ),
            ),
            # a tag listed here must also be a row of studio.models.openclip_tags.KNOWN (a test checks)
            known=(
                Known("openclip:ViT-B-32/openai", "CLIP (paper)", "open_clip_torch; ~600 MB of weights"),
                Known(
                    "openclip:ViT-H-14/laion2b_s32b_b79k",
                    "ImageBind's image-text towers (paper)",
                    "open_clip_torch; ~4 GB, a GPU",
                ),
                *_SMALL_ITR,
            ),
        ),
        Backend(
            name="hf-clip",
            kind="itr",
            load="studio.models.hf_clip:load_spec",
            locate=_HF_FIND,
            requires=("torch", "transformers"),
            forms=(("hf-clip:REPO_OR_DIR", "transformers CLIPModel ITR model, hub repo id or local folder"),),
            known=(
                Known(
                    "hf-clip:openai/clip-vit-base-patch32",
                    "CLIP (paper), transformers weights",
                    "transformers; ~600 MB",
                ),
            ),
        ),
        Backend(
            name="hf-vqa",
            kind="vqa",
            load="studio.models.hf_vqa:load_blip_spec",
            locate=_HF_FIND,
            requires=("torch", "transformers"),
            forms=(
                (
                    "hf-vqa:REPO_OR_DIR",
                    "transformers BLIP VQA model (BlipForQuestionAnswering), repo id or folder",
                ),
            ),
            known=(
                Known(
                    "hf-vqa:Salesforce/blip-vqa-base",
                    "OFA's place (paper): BLIP VQA base",
                    "transformers; ~1.5 GB",
                ),
            ),
        ),
        Backend(
            name="hf-blip2",
            kind="vqa",
            load="studio.models.hf_vqa:load_blip2_spec",
            locate=_HF_FIND,
            requires=("torch", "transformers"),
            forms=(
                (
                    "hf-blip2:REPO_OR_DIR",
                    "transformers BLIP-2 VQA model (Blip2ForConditionalGeneration), repo id or folder",
                ),
            ),
            known=(
                Known("hf-blip2:Salesforce/blip2-opt-2.7b", "BLIP-2 (paper)", "transformers; ~15 GB, a GPU"),
            ),
        ),
        Backend(
            name="hf-vlm",
            kind="vqa",
            load="studio.models.hf_vlm:load_spec",
            locate=_HF_FIND,
            requires=("torch", "transformers"),
            forms=(
                (
                    "hf-vlm:REPO_OR_DIR",
                    "transformers chat VLM (SmolVLM/Idefics3, Qwen2-VL) as yes/no VQA, P(yes) at the first token",
                ),
            ),
            known=(
                Known(
                    "hf-vlm:HuggingFaceTB/SmolVLM-256M-Instruct",
                    "small modern VQA: SmolVLM 256M (one 512 px view per copy)",
                    "transformers; ~0.5 GB",
                ),
                Known(
                    "hf-vlm:HuggingFaceTB/SmolVLM-500M-Instruct",
                    "small modern VQA: SmolVLM 500M (one 512 px view per copy)",
                    "transformers; ~1 GB",
                ),
                Known(
                    "hf-vlm:Qwen/Qwen2-VL-2B-Instruct",
                    "modern VQA: Qwen2-VL 2B (448 px, 256 image tokens per copy)",
                    "transformers; ~4.5 GB, a GPU",
                ),
            ),
        ),
        Backend(
            name="openclip-random",
            kind="itr",
            load="studio.models.random_arch:load_spec",
            locate="studio.models.random_arch:find_weights",
            check=_random_target,
            requires=("torch", "open_clip"),
            forms=(
                (
                    "openclip-random:ARCH/TAG",
                    "open_clip ARCH with RANDOM weights and TAG's preprocessing: real cost, meaningless scores",
                ),
            ),
            known=tuple(
                Known(
                    f"openclip-random:{arch}/{c.tag}",
                    f"nothing: random weights of the real {arch}, for cost and plumbing",
                    "open_clip_torch; built on first use",
                )
                for arch, c in COSTS.items()
                if arch != "ViT-B-32"
            ),
        ),
        Backend(
            name="tiny",
            kind={"itr": "itr", "vqa": "vqa"},
            load="studio.models.tiny:load_spec",
            locate="studio.models.tiny:find_weights",
            requires=("torch", "open_clip", "transformers"),
            forms=(
                (
                    "tiny:itr",
                    "tiny open_clip model with random weights (tests only: its scores mean nothing)",
                ),
                (
                    "tiny:vqa",
                    "tiny BLIP VQA model with random weights (tests only: its answers mean nothing)",
                ),
            ),
            known=(
                Known("tiny:itr", "nothing: random weights, for tests", "nothing (built on first use)"),
                Known("tiny:vqa", "nothing: random weights, for tests", "nothing (built on first use)"),
            ),
        ),
        Backend(
            name="onnx",
            kind="itr",
            load="studio.models.onnx_backend:load_spec",
            locate="studio.models.onnx_backend:find_weights",
            check=_onnx_target,
            requires=("onnxruntime",),
            extra="onnx",
            forms=(
                (
                    "onnx:FILE.onnx",
                    "an ITR image tower written by `studio export --onnx`, run by onnxruntime (no torch, no text side)",
                ),
            ),
        ),
    ]
)


def register(backend: Backend, *, replace: bool = False) -> Backend:
    """Add a backend from outside this package (as open_clip's add_model_config adds an architecture)."""
    return BACKENDS.register(backend, replace=replace)


def spec_forms() -> list[tuple[str, str]]:
    """(form, what it is) for every registered backend, in registry order."""
    return BACKENDS.forms()


def parse_spec(spec: str) -> ModelSpec:
    """Split and check a spec string without loading anything."""
    return BACKENDS.parse(spec)[0]


def create_scorer(spec: str, *, device: str | None = None) -> ITRScorer | VQAScorer:
    """Load the model a spec names (from disk, or downloaded when online) in eval mode.

    device: "cpu", "cuda", ...; None picks the GPU when there is one.
    Raises SpecError for a malformed spec, MissingLibraryError when the backend's library (torch) is not installed,
    MissingWeightsError when the weights are not on this machine and ModelLoadError when they are but the library
    cannot load them.
    """
    ms, backend = BACKENDS.parse(spec)
    missing = backend.missing_module()
    if missing:
        raise MissingLibraryError(str(ms), missing, backend.extra)
    return call(backend.load, ms, device)


@dataclass(frozen=True)
class KnownSpec:
    spec: str
    kind: str
    stands_for: str
    needs: str
    available: bool
    where: str  # the weights found, or why not


def weights_status(spec: str) -> tuple[bool, str]:
    """Whether a spec's weights are on this machine, looking on disk only (never the network, never torch for the
    listed specs)."""
    ms, backend = BACKENDS.parse(spec)
    try:
        return True, call(backend.locate, ms)
    except MissingWeightsError as err:
        return False, "missing; looked for: " + "; ".join(err.looked_for)


def catalogue() -> list[Known]:
    """The specs worth listing (the paper's counterparts and the tiny models), without looking for weights."""
    return [row for b in BACKENDS for row in b.known]


def known_specs() -> list[KnownSpec]:
    """The listed specs with whether their weights are here."""
    out = []
    for row in catalogue():
        ok, where = weights_status(row.spec)
        out.append(KnownSpec(row.spec, parse_spec(row.spec).kind, row.stands_for, row.needs, ok, where))
    return out
