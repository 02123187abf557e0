"""Where open_clip's pretrained tags keep their weights, as data, so finding them on disk needs no open_clip.

Importing open_clip imports torch (seconds on a small machine, and absent on a robot that runs ONNX), yet
`studio models` and the Model tab only ask "are this tag's weights here?". The answer needs two strings per tag
(its Hugging Face hub file and its download URL), copied here from open_clip's registry; tests/test_models_registry.py
checks every row against open_clip's own `get_pretrained_cfg`, so a row that drifts fails a test instead of a lookup.
A tag not listed here still works: `pretrained_cfg` asks open_clip (and so imports torch) for it.

To list another tag, add one row (what open_clip's `get_pretrained_cfg(arch, tag)` says for "hf_hub" and "url").
"""

from __future__ import annotations

#: (architecture, pretrained tag) → the fields of open_clip's pretrained config that locate the weights.
KNOWN: dict[tuple[str, str], dict[str, str]] = {
    ("ViT-B-32", "openai"): {"hf_hub": "timm/vit_base_patch32_clip_224.openai/", "url": ""},
    ("ViT-H-14", "laion2b_s32b_b79k"): {"hf_hub": "laion/CLIP-ViT-H-14-laion2B-s32B-b79K/", "url": ""},
    ("MobileCLIP2-S0", "dfndr2b"): {"hf_hub": "timm/MobileCLIP2-S0-OpenCLIP/", "url": ""},
    ("MobileCLIP2-S2", "dfndr2b"): {"hf_hub": "timm/MobileCLIP2-S2-OpenCLIP/", "url": ""},
    ("MobileCLIP2-B", "dfndr2b"): {"hf_hub": "timm/MobileCLIP2-B-OpenCLIP/", "url": ""},
    ("PE-Core-B-16", "meta"): {"hf_hub": "timm/PE-Core-B-16/", "url": ""},
    ("EVA02-B-16", "merged2b_s8b_b131k"): {
        "hf_hub": "timm/eva02_base_patch16_clip_224.merged2b_s8b_b131k/",
        "url": "",
    },
    ("ViT-B-16-SigLIP2", "webli"): {"hf_hub": "timm/ViT-B-16-SigLIP2/", "url": ""},
}


def pretrained_cfg(arch: str, pretrained: str) -> dict:
    """open_clip's "hf_hub"/"url" for a tag, from the table when listed (no torch), else from open_clip itself.

    Returns {} for a tag open_clip does not know (then `pretrained` is taken as a file path).
    """
    hit = KNOWN.get((arch, pretrained))
    if hit is not None:
        return dict(hit)
    from open_clip.pretrained import get_pretrained_cfg

    return dict(get_pretrained_cfg(arch, pretrained) or {})
