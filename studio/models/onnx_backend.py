"""An ITR image tower exported as ONNX (`studio export --onnx`), run by onnxruntime: the robot's scorer without torch.

It takes the model inputs of the resize-first orders (studio.models.preprocess.resize_first_inputs, numpy and
OpenCV only) and returns the L2-normalised image embeddings the torch model gives; it has no text side, which an
exported ITR recognizer does not need (its prompts are folded into one direction).

What its weights_sha256 means: the sha256 of the checkpoint the graph was exported FROM, written into the .onnx
file's metadata by the exporter, which ran that checkpoint. So a recognizer tuned with torch names the same
weights whichever backend runs it, and `Recognizer.load` refuses other weights the same way for both. The .onnx
file's own sha256 (the recognizer's `onnx.sha256`) is checked separately, before the graph is run.

Every file onnxruntime would read is checked before it reads any: the graph's bytes are read once, hashed, and
handed to onnxruntime from memory; the external-data files the graph names (studio.models.onnx_files) must be bare
names beside it, each with its sha256 in the recognizer (`onnx.external`), and they too are read once, hashed and
given from memory, with onnxruntime's external-data folder pointed at an empty one, so it opens nothing on disk.

Nothing here imports torch (a test runs it where importing torch fails).
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from studio.bounded import read_capped
from studio.models import onnx_files, onnx_ops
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
    """embed_inputs only: a resize-first order's model inputs → (n, d) unit vectors."""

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
            f"{self.spec}: an ONNX image tower takes a resize-first order's model inputs (embed_inputs); "
            "the shift-then-resize order preprocesses in torch"
        )

    def embed_texts(self, texts: Sequence[str]) -> np.ndarray:
        raise NotImplementedError(
            f"{self.spec}: an ONNX image tower has no text side; tune and export with the torch model"
        )


#: The largest .onnx graph read (protobuf's own limit: onnxruntime cannot parse a larger one) and the largest
#: external-data file (a ViT-bigG image tower's weights are 7 GB): checked on the opened file before it is read.
MAX_GRAPH_BYTES = 2**31 - 1
MAX_EXTERNAL_BYTES = 8 * 10**9


def _read(path: Path, what: str) -> bytes:
    """The bytes of a regular file of bounded size (never a FIFO or a device; fstat'ed once open, before a byte is
    read, and read with a cap: studio.bounded); ModelLoadError naming it and the limit otherwise."""
    if not os.path.lexists(path):
        raise FileNotFoundError(
            f"the ONNX image tower's {what} {path} is missing: copy it beside the recognizer JSON (`studio export "
            "--onnx` writes them together), or load with the torch backend"
        )
    limit = MAX_GRAPH_BYTES if what == "graph" else MAX_EXTERNAL_BYTES
    return read_capped(path, limit, what=f"ONNX {what} file", error=ModelLoadError)


def _mismatch(path: Path, have: str, want: str, field: str) -> ModelLoadError:
    return ModelLoadError(
        f"{path}: sha256 {have[:12]}… differs from the recognizer's {field} {want[:12]}…; the file was changed or "
        "belongs to another export — copy the files written by `studio export --onnx` together"
    )


def external_data(path: Path, graph: bytes, expect: Mapping[str, str] | None) -> dict[str, bytes]:
    """The external-data files the graph loads (name → bytes), each checked: a bare name beside the graph, and,
    when `expect` is given (a recognizer's `onnx.external`), a file whose sha256 it lists. ModelLoadError else."""
    try:
        names = onnx_files.external_files(graph)
    except onnx_files.OnnxFormatError as err:
        raise ModelLoadError(f"{path}: not an ONNX graph this studio can check ({err})") from None
    out: dict[str, bytes] = {}
    for name in names:
        if not name or name in (".", "..") or "/" in name or "\\" in name or len(name.encode()) > 255:
            raise ModelLoadError(
                f"{path}: the graph loads external data from {name[:100]!r}, which is not a file beside it"
            )
        if expect is not None and name not in expect:
            raise ModelLoadError(
                f"{path}: the graph loads external data from {name}, which the recognizer's checksums do not "
                "cover (onnx.external): export again with `studio export --onnx`"
            )
        data = _read(path.parent / name, "external data")
        if expect is not None:
            have = hashlib.sha256(data).hexdigest()
            if have != expect[name]:
                raise _mismatch(path.parent / name, have, expect[name], f"onnx.external[{name!r}]")
        out[name] = data
    return out


def load(
    path: str | Path,
    *,
    expect_sha256: str | None = None,
    expect_external: Mapping[str, str] | None = None,
    threads: int | None = None,
    trust_onnx: bool = False,
    device: str | None = None,
) -> OnnxITRScorer:
    """The scorer of an exported tower. expect_sha256: the recognizer's onnx.sha256; expect_external: its
    onnx.external ({file: sha256}, empty when the graph is self-contained). Both are checked before onnxruntime
    reads anything; with expect_sha256 given, external data not listed in expect_external is refused.

    threads: intra-op threads, with the pool's spinning off (None: onnxruntime's defaults, one spinning thread
    per core). trust_onnx: run a graph with operators outside the allowlist (studio.models.onnx_ops). device:
    cpu (None) or cuda[:N], onnxruntime's CUDA provider: studio.models.gpu.DeviceError names what is missing
    where this onnxruntime has none, before any file is read."""
    from studio.models.gpu import onnx_provider_options, onnx_providers

    device = device or "cpu"
    if device != "cpu":
        import onnxruntime as ort

        providers = onnx_providers(device, ort.get_available_providers())
    else:
        providers = ["CPUExecutionProvider"]
    path = Path(path)
    graph = _read(path, "graph")
    if expect_sha256 is not None:
        have = hashlib.sha256(graph).hexdigest()
        if have != expect_sha256:
            raise _mismatch(path, have, expect_sha256, "onnx.sha256")
    external = external_data(path, graph, dict(expect_external or {}) if expect_sha256 is not None else None)
    if not trust_onnx:  # a cost bound: no control flow, no data-sized outputs (studio.models.onnx_ops)
        try:
            onnx_ops.check_ops(graph, str(path))
        except onnx_ops.OnnxOpRefused as err:
            raise ModelLoadError(str(err)) from None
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
        with tempfile.TemporaryDirectory(prefix="studio-onnx-") as nothing_here:
            # onnxruntime looks for external data here (an empty folder): only the checked bytes below are used.
            opts.add_session_config_entry(
                "session.model_external_initializers_file_folder_path", nothing_here
            )
            if external:
                buffers = [np.frombuffer(b, np.uint8) for b in external.values()]
                opts.add_external_initializers_from_files_in_memory(
                    list(external), buffers, [len(b) for b in external.values()]
                )
            session = ort.InferenceSession(
                graph,
                opts,
                providers=providers,
                provider_options=onnx_provider_options(device, providers),
            )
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
        device=device,
        preprocess=ImagePreprocess(**{**pre, "mean": tuple(pre["mean"]), "std": tuple(pre["std"])}),
        description=f"ONNX image tower of {meta[META_SPEC]} (onnxruntime {ort.__version__})",
        backend_info={"backend": "onnx", "exported_from": json.loads(meta.get(META_BACKEND, "{}"))},
    )
    scorer.session, scorer.path, scorer.dim = session, str(path), int(meta.get(META_DIM, 0))
    return scorer


# ---------------------------------------------------------------------------------------------- registry hooks


def load_spec(spec: ModelSpec, device: str | None = None) -> OnnxITRScorer:
    """The registry's loader: `onnx:PATH.onnx` → scorer (cuda: onnxruntime's CUDA provider; else the CPU)."""
    return load(spec.target, device=device if device and device != "cpu" else None)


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
