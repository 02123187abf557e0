"""`studio export --onnx`: the recognizer's ITR image tower written as ONNX beside its JSON, and the JSON's `onnx`
field naming it. Here (the recognizer stage) rather than in studio.models: the checks are the recognizer's, and
models never import a later stage.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from studio.augment import RESIZE_FIRST, RESIZE_ORDERS, resizes_first
from studio.recognizer.format import RecognizerError


def attach_beside(doc: dict[str, Any], scorer: Any, json_path: str | os.PathLike) -> dict[str, Any]:
    """Write the tower as <json stem>.onnx beside the recognizer file and return the document with its `onnx`
    field (the caller saves the JSON after, so the JSON never names a file that is not there yet)."""
    from studio.models.onnx_export import export_image_tower  # torch, onnx: only when exporting

    if doc["kind"] != "itr":
        raise RecognizerError("--onnx exports an ITR image tower; this recognizer is VQA")
    if not resizes_first(str(doc["preprocess"].get("order"))):
        raise RecognizerError(
            f"--onnx needs a recognizer of a resize-first augmentation order ({' or '.join(map(repr, RESIZE_ORDERS))}: "
            f"its inputs are prepared without torch); this one is {doc['preprocess'].get('order')!r}: set the "
            f"project's settings.augment_order to {RESIZE_FIRST!r} and tune again (or export --setting all)"
        )
    if scorer.weights_sha256 != doc["model"]["weights_sha256"]:
        raise RecognizerError("the model here is not the one the recognizer names (weights_sha256 differs)")
    target = Path(json_path).with_suffix(".onnx")
    files = export_image_tower(scorer, target)  # {"sha256"} and, over protobuf's 2 GB, {"external"}
    return {**doc, "onnx": {"file": target.name, **files}}
