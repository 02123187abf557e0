"""Write an ITR scorer's image tower as ONNX (what `studio export --onnx` puts beside the recognizer JSON).

The graph maps the resize-then-shift order's model inputs (n, 3, H, W) float32 to the L2-normalised embeddings,
exactly what the scorer's embed_inputs computes in torch, with a dynamic batch. The exporter records in the file's
metadata the preprocessing, the spec and the sha256 of the checkpoint it ran (studio.models.onnx_backend says why
that is the tower's weights_sha256). Needs torch, onnx and onnxscript (the [studio] extra): torch.onnx.export
defaults to the dynamo exporter.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path
from typing import Any

from studio.atomic import write_bytes_atomic
from studio.models.onnx_backend import (
    INPUT_NAME,
    META_BACKEND,
    META_DIM,
    META_PREPROCESS,
    META_SPEC,
    META_WEIGHTS,
    file_sha256,
)

OPSET = 18


def _tower(scorer: Any):
    """A torch module: model inputs → unit embeddings, for the open_clip and transformers CLIP scorers."""
    import torch

    model = scorer.model
    if hasattr(model, "encode_image"):  # open_clip (and the tiny model)

        def features(x):
            return model.encode_image(x)

    elif hasattr(model, "get_image_features"):  # transformers CLIPModel
        from studio.models.hf_clip import _pooled

        def features(x):
            return _pooled(model.get_image_features(pixel_values=x))

    else:
        raise ValueError(
            f"model {scorer.spec!r}: no image tower to export (open_clip and hf-clip models have one)"
        )

    class Tower(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.model = model

        def forward(self, pixels):
            v = features(pixels).float()
            return v / v.norm(dim=-1, keepdim=True).clamp_min(1e-12)

    return Tower().eval()


class _quiet_optimizer:
    """onnxscript's constant folder warns once per ViT block that it leaves a Split alone: harmless, and the CLI's
    output should stay the summary."""

    def __enter__(self) -> None:
        import logging

        self.logger = logging.getLogger("onnxscript.optimizer._constant_folding")
        self.level = self.logger.level
        self.logger.setLevel(logging.ERROR)

    def __exit__(self, *exc) -> bool:
        self.logger.setLevel(self.level)
        return False


def export_image_tower(scorer: Any, path: str | os.PathLike) -> str:
    """Write `path` (atomically) and return its sha256."""
    import onnx
    import torch

    if scorer.kind != "itr":
        raise ValueError(f"model {scorer.spec!r} is {scorer.kind}: only an ITR image tower can be exported")
    pre = scorer.preprocess
    tower = _tower(scorer).to("cpu")
    example = torch.zeros((2, 3, pre.height, pre.width), dtype=torch.float32)
    with torch.inference_mode(False), torch.no_grad(), _quiet_optimizer():
        dim = int(tower(example).shape[-1])
        program = torch.onnx.export(
            tower,
            (example,),
            input_names=[INPUT_NAME],
            output_names=["embedding"],
            dynamic_shapes={"pixels": {0: torch.export.Dim("batch", min=1, max=4096)}},
            opset_version=OPSET,
            dynamo=True,
            verbose=False,
        )
    proto = program.model_proto
    meta = {
        META_PREPROCESS: json.dumps({**asdict(pre), "mean": list(pre.mean), "std": list(pre.std)}),
        META_WEIGHTS: scorer.weights_sha256,
        META_SPEC: scorer.spec,
        META_BACKEND: json.dumps(scorer.backend_info, sort_keys=True),
        META_DIM: str(dim),
    }
    del proto.metadata_props[:]
    for k, v in meta.items():
        entry = proto.metadata_props.add()
        entry.key, entry.value = k, v
    onnx.checker.check_model(proto)
    target = Path(path)
    write_bytes_atomic(target, proto.SerializeToString())
    if scorer.device != "cpu":
        scorer.model.to(scorer.device)
    return file_sha256(target)
