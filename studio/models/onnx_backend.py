"""An ITR image tower exported as ONNX (`studio export --onnx`), run by onnxruntime: the robot's scorer without torch.

It takes the model inputs of the resize-then-shift order (studio.models.preprocess.resize_first_inputs, numpy and
OpenCV only) and returns the L2-normalised image embeddings the torch model gives; it has no text side, which an
exported ITR recognizer does not need (its prompts are folded into one direction).

What its weights_sha256 means: the sha256 of the checkpoint the graph was exported FROM, written into the .onnx
file's metadata by the exporter, which ran that checkpoint. So a recognizer tuned with torch names the same
weights whichever backend runs it, and `Recognizer.load` refuses other weights the same way for both. The .onnx
file's own sha256 (the recognizer's `onnx.sha256`) is checked separately, before the graph is run.

Nothing here imports torch (a test runs it where importing torch fails).
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from studio.models.base import ITRScorer, ModelLoadError
from studio.models.preprocess import ImagePreprocess

if TYPE_CHECKING:
    from studio.models.registry import ModelSpec

#: the metadata keys the exporter writes into the .onnx file (studio.models.onnx_export)
META_PREPROCESS = "studio.preprocess"
META_WEIGHTS = "studio.weights_sha256"
META_SPEC = "studio.spec"
META_BACKEND = "studio.backend_info"
META_DIM = "studio.dim"
INPUT_NAME = "pixels"


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


class OnnxITRScorer(ITRScorer):
    """embed_inputs only: the resize-then-shift order's model inputs → (n, d) unit vectors."""

    session: Any = None
    path: str = ""
    dim: int = 0

    def embed_inputs(self, inputs: Any) -> np.ndarray:
        x = np.ascontiguousarray(inputs, dtype=np.float32)
        if x.ndim != 4 or x.shape[0] == 0:
            return np.zeros((0, self.dim), np.float32)
        return np.ascontiguousarray(self.session.run(None, {INPUT_NAME: x})[0], dtype=np.float32)

    def embed_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        raise NotImplementedError(
            f"{self.spec}: an ONNX image tower takes the resize-then-shift order's model inputs (embed_inputs); "
            "the shift-then-resize order preprocesses in torch"
        )

    def embed_texts(self, texts: Sequence[str]) -> np.ndarray:
        raise NotImplementedError(
            f"{self.spec}: an ONNX image tower has no text side; tune and export with the torch model"
        )


def load(path: str | Path, *, expect_sha256: str | None = None, threads: int | None = None) -> OnnxITRScorer:
    """The scorer of an exported tower; expect_sha256: the recognizer's onnx.sha256, checked before loading.

    threads: intra-op threads, with the pool's spinning off (None: onnxruntime's defaults, one spinning thread
    per core)."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(
            f"the ONNX image tower {path} is missing: copy it beside the recognizer JSON (`studio export --onnx` "
            "writes both), or load with the torch backend"
        )
    if expect_sha256 is not None:
        have = file_sha256(path)
        if have != expect_sha256:
            raise ModelLoadError(
                f"{path}: sha256 {have[:12]}… differs from the recognizer's onnx.sha256 {expect_sha256[:12]}…; "
                "the file was changed or belongs to another export — copy the pair written by `studio export --onnx`"
            )
    import onnxruntime as ort

    opts = ort.SessionOptions()
    if threads:
        # Spinning: onnxruntime's pool threads busy-wait between runs, which at 10-30 frames a second is most of
        # a core each for a model that needs a few ms (studio.bench.node). With a count given, they sleep.
        opts.intra_op_num_threads = int(threads)
        opts.inter_op_num_threads = 1
        opts.add_session_config_entry("session.intra_op.allow_spinning", "0")
        opts.add_session_config_entry("session.inter_op.allow_spinning", "0")
    try:
        session = ort.InferenceSession(str(path), opts, providers=["CPUExecutionProvider"])
    except Exception as err:  # onnxruntime raises its own exception types
        raise ModelLoadError(f"{path}: onnxruntime cannot load it ({type(err).__name__}: {err})") from err
    meta = session.get_modelmeta().custom_metadata_map
    missing = [k for k in (META_PREPROCESS, META_WEIGHTS, META_SPEC) if k not in meta]
    if missing:
        raise ModelLoadError(
            f"{path}: not an image tower written by `studio export --onnx` (metadata {', '.join(missing)} missing)"
        )
    pre = json.loads(meta[META_PREPROCESS])
    scorer = OnnxITRScorer(
        spec=f"onnx:{path}",
        weights_sha256=meta[META_WEIGHTS],
        device="cpu",
        preprocess=ImagePreprocess(**{**pre, "mean": tuple(pre["mean"]), "std": tuple(pre["std"])}),
        description=f"ONNX image tower of {meta[META_SPEC]} (onnxruntime {ort.__version__})",
        backend_info={"backend": "onnx", "exported_from": json.loads(meta.get(META_BACKEND, "{}"))},
    )
    scorer.session, scorer.path, scorer.dim = session, str(path), int(meta.get(META_DIM, 0))
    return scorer


# ---------------------------------------------------------------------------------------------- registry hooks


def load_spec(spec: ModelSpec, device: str | None = None) -> OnnxITRScorer:
    """The registry's loader: `onnx:PATH.onnx` → scorer (CPU; device is ignored)."""
    return load(spec.target)


def find_weights(spec: ModelSpec) -> str:
    from studio.models.weights import MissingWeightsError

    if not Path(spec.target).is_file():
        raise MissingWeightsError(
            str(spec),
            "an ONNX image tower",
            [spec.target],
            ["write it with `studio export PROJECT -o FILE.json --onnx` (the .onnx lies beside the JSON)"],
        )
    return spec.target
