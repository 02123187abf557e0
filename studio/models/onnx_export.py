"""Write an ITR scorer's image tower as ONNX (what `studio export --onnx` puts beside the recognizer JSON).

The graph maps a resize-first order's model inputs (n, 3, H, W) float32 to the L2-normalised embeddings,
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


#: The largest graph written as one self-contained file: protobuf cannot serialise a message of 2 GiB or more, so a
#: bigger tower keeps its weights in one external-data file beside it (its sha256 in the recognizer's onnx.external).
SINGLE_FILE_LIMIT = 2**31 - 2**20
EXTERNAL_MIN_BYTES = 1024  # as onnx's own size_threshold


class ExportWriteError(ValueError):
    """A file of the export could not be written (a full disk): the message names it; nothing partial is left."""


def export_image_tower(
    scorer: Any, path: str | os.PathLike, *, single_file_limit: int = SINGLE_FILE_LIMIT
) -> dict[str, Any]:
    """Write the tower to `path` (atomically) and return the recognizer's `onnx` field for it, less the file name:
    {"sha256": the graph's} and, for a tower over `single_file_limit`, "external": {data file: its sha256}."""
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
    target = Path(path)
    external: dict[str, str] = {}
    if proto.ByteSize() <= single_file_limit:
        onnx.checker.check_model(proto)
        _write(target, proto.SerializeToString(), "the ONNX image tower")
    else:
        external = _move_weights_out(proto, target)
        _write(target, proto.SerializeToString(), "the ONNX image tower")
        onnx.checker.check_model(str(target))  # by path: the checker reads the weights beside it
    if scorer.device != "cpu":
        scorer.model.to(scorer.device)
    field: dict[str, Any] = {"sha256": file_sha256(target)}
    if external:
        field["external"] = external
    return field


def _write(target: Path, data: bytes, what: str) -> None:
    try:
        write_bytes_atomic(target, data)
    except OSError as err:
        raise ExportWriteError(
            f"{target}: {what} could not be written ({err.strerror or err}; disk full?); nothing partial was "
            "left there: free some space and export again"
        ) from None


def _move_weights_out(proto: Any, target: Path) -> dict[str, str]:
    """Put every initializer's bytes into one file <target>.data (written atomically), the graph naming it; returns
    {file name: sha256}."""
    from onnx.external_data_helper import set_external_data

    name = target.name + ".data"
    blob = bytearray()
    for tensor in proto.graph.initializer:
        if not tensor.HasField("raw_data") or len(tensor.raw_data) < EXTERNAL_MIN_BYTES:
            continue  # small tensors (shapes, constants) stay in the graph: shape inference reads them
        blob.extend(b"\0" * (-len(blob) % 64))  # each tensor aligned, as onnx writes them
        offset, raw = len(blob), tensor.raw_data
        blob.extend(raw)
        set_external_data(tensor, location=name, offset=offset, length=len(raw))
        tensor.data_location = tensor.EXTERNAL
        tensor.ClearField("raw_data")
    _write(target.with_name(name), bytes(blob), "the ONNX tower's weights")
    return {name: file_sha256(target.with_name(name))}
