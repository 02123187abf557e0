"""An int8 image tower (`studio export --onnx --int8`): the fp32 ONNX tower quantized by onnxruntime.quantization.

Why: a robot CPU pays N_rand forwards per frame; int8 matmuls do about twice the work per cycle of fp32 ones.
Two methods: dynamic (weights int8, activations quantized per batch at run time: no calibration data, no
accuracy lost to a bad activation range) and static (weights and activations int8, activation ranges calibrated
on the project's own images, QDQ format). Which to ship is decided by measurement (docs/benchmarks.md "int8");
the measurement against fp32 on the project's labelled images is studio.cli.int8_export's.

The quantized file keeps the fp32 file's metadata (preprocessing, weights sha256, spec: studio.models.onnx_backend
reads them) and adds studio.quantization; it is self-contained (the quantizer would otherwise write external data
that the recognizer's checksums do not name).
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

from studio.atomic import write_bytes_atomic
from studio.models.onnx_backend import INPUT_NAME, file_sha256

METHODS = ("dynamic", "static")
#: the operators dynamic quantization turns to int8 (see quantize_tower)
DYNAMIC_OPS = ("MatMul",)
META_QUANT = "studio.quantization"


def quantize_tower(
    fp32: str | os.PathLike,
    target: str | os.PathLike,
    method: str = "dynamic",
    calibration: Iterable[np.ndarray] | None = None,
) -> dict[str, Any]:
    """Write the int8 tower of the fp32 graph `fp32` to `target` (atomically); returns {"sha256": …}.

    calibration (static only): batches (n, 3, H, W) of model inputs the activation ranges are measured on."""
    import onnx
    from onnxruntime.quantization import QuantFormat, QuantType, quantize_dynamic, quantize_static

    if method not in METHODS:
        raise ValueError(f"int8 method must be one of {', '.join(METHODS)}, not {method!r}")
    src = onnx.load(str(fp32))
    meta = {p.key: p.value for p in src.metadata_props}
    with tempfile.TemporaryDirectory(prefix="studio-int8-") as tmp:
        out = Path(tmp) / "int8.onnx"
        # the exporter's graph has no value_info for every tensor: shapes inferred first, as the quantizer wants
        prepared = Path(tmp) / "prepared.onnx"
        onnx.save(onnx.shape_inference.infer_shapes(src), str(prepared))
        if method == "dynamic":
            # MatMul only: onnxruntime's ConvInteger (what Conv becomes) is slower than its fp32 Conv — quantizing
            # the patch embedding too left ViT-B-32 at 1.56× of fp32, MatMul only gives 2.10× (one thread,
            # random weights; docs/benchmarks.md "int8")
            quantize_dynamic(
                str(prepared),
                str(out),
                weight_type=QuantType.QInt8,
                per_channel=False,
                op_types_to_quantize=list(DYNAMIC_OPS),
            )
        else:
            batches = [np.ascontiguousarray(b, np.float32) for b in (calibration or [])]
            if not batches:
                raise ValueError("static int8 needs calibration images (the project's labelled images)")
            quantize_static(
                str(prepared),
                str(out),
                _Reader(batches),
                quant_format=QuantFormat.QDQ,
                activation_type=QuantType.QInt8,
                weight_type=QuantType.QInt8,
                per_channel=True,
                extra_options={"ActivationSymmetric": True},
            )
        q = onnx.load(str(out))
        del q.metadata_props[:]
        for k, v in {**meta, META_QUANT: method}.items():
            entry = q.metadata_props.add()
            entry.key, entry.value = k, v
        data = q.SerializeToString()
    write_bytes_atomic(Path(target), data)
    return {"sha256": file_sha256(target)}


class _Reader:
    """onnxruntime's CalibrationDataReader protocol over in-memory batches."""

    def __init__(self, batches: list[np.ndarray]):
        self._it = iter(batches)

    def get_next(self) -> dict[str, np.ndarray] | None:
        b = next(self._it, None)
        return None if b is None else {INPUT_NAME: b}

    def rewind(self) -> None:  # not needed for MinMax; kept for the protocol
        pass
