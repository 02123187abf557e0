"""Scoring through onnxruntime: a torch ITR scorer whose image tower runs as ONNX, everything else unchanged.

Why: onnxruntime runs the same image tower in about half of torch's time on this CPU (studio.bench.speed), and the
image copies are nearly all of a scoring run's work. The tower is exported once per model (studio.models.onnx_export,
the same graph `studio export --onnx` ships) and kept in $STUDIO_CACHE/onnx/ under the weights' sha256 and the
scorer's cache identity, with the graph's own sha256 beside it, checked before onnxruntime reads it (as a
recognizer's tower is: studio.models.onnx_backend.load).

What stays the torch scorer's: the text tower (texts are few and cached), the preprocessing and, above all, the
cache identity, so a score computed through either back end is the same cache entry. That holds because the two
agree to float rounding (tests/test_onnx_scoring.py: the score matrices within 1e-4).
"""

from __future__ import annotations

import json
import os
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from studio.atomic import write_bytes_atomic
from studio.models.base import ModelLoadError

#: what `--backend` takes: auto (onnxruntime where it is installed and the model has an exportable image tower)
SCORING_BACKENDS = ("auto", "torch", "onnx")


class OnnxScoringError(ValueError):
    """--backend onnx asked for a model or a machine that cannot score through onnxruntime: the message says why."""


def onnx_cache_dir() -> Path:
    from studio.models.weights import cache_root

    return cache_root() / "onnx"


class OnnxTowerScorer:
    """The torch scorer `inner` with embed_images / embed_inputs run by an onnxruntime session of its tower.

    Every other attribute (spec, weights_sha256, preprocess, cache_identity, embed_texts, text_context, card …) is
    the inner scorer's, so code that reads a scorer cannot tell them apart except by `scoring_backend`."""

    scoring_backend = "onnx"
    #: not the torch tower's: its fp32 session on a GPU would need about twice the fp16 batch's memory, so
    #: scoring keeps COPY_BATCH copies a batch (studio.models.gpu.copy_batch)
    memory_batch = None

    def __init__(self, inner: Any, tower: Any, path: Path):
        self.inner, self.tower, self.onnx_path = inner, tower, path
        self._identity = fp32_identity(inner)

    def cache_identity(self) -> str:
        """The inner scorer's, less a CUDA scorer's fp16 precision: the ONNX tower runs fp32 on either device, so
        its scores are the CPU's entries (studio.models.gpu)."""
        return self._identity

    def __getattr__(self, name: str) -> Any:
        # only reached for names not set on the wrapper: the torch scorer answers them
        if name == "inner":
            raise AttributeError(name)
        return getattr(self.inner, name)

    def embed_inputs(self, inputs: Any) -> np.ndarray:
        """(n, 3, H, W) model inputs (numpy or a torch tensor) → (n, d) unit embeddings, through onnxruntime."""
        if hasattr(inputs, "numpy"):  # a torch tensor from the shift-then-resize preprocessing
            inputs = inputs.detach().cpu().numpy()
        x = np.asarray(inputs, np.float32) if inputs is not None else np.zeros((0,), np.float32)
        if x.ndim != 4 or len(x) == 0:
            dim = self.tower.dim or 0
            return np.zeros((0, dim), np.float32)
        return self.tower.embed_inputs(x)

    def embed_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """The paper's order: the torch scorer's own preprocessing (float copies → model inputs), then ONNX."""
        from studio.models.base import as_float_images

        imgs = as_float_images(images)
        if not imgs:
            return np.zeros((0, self.tower.dim or 0), np.float32)
        return self.embed_inputs(self.inner.preprocess.batch(imgs))


def fp32_identity(scorer: Any) -> str:
    """The cache identity `scorer` has in fp32: its own, or (a CUDA scorer under fp16 autocast) the one it would
    have without the precision field."""
    info = getattr(scorer, "backend_info", None) or {}
    if "precision" not in info:
        return scorer.cache_identity()
    import dataclasses

    plain = dataclasses.replace(scorer, backend_info={k: v for k, v in info.items() if k != "precision"})
    return plain.cache_identity()


def _provider_problem(device: str) -> str | None:
    """Why onnxruntime cannot run a tower on `device` here (None: it can)."""
    if device == "cpu":
        return None
    import onnxruntime as ort

    from studio.models.gpu import DeviceError, onnx_providers

    try:
        onnx_providers(device, ort.get_available_providers())
    except DeviceError as err:
        return str(err)
    return None


def _exportable(scorer: Any) -> str | None:
    """Why this scorer's image tower cannot go to onnxruntime (None: it can)."""
    if getattr(scorer, "kind", None) != "itr":
        return f"model {scorer.spec!r} is {getattr(scorer, 'kind', '?')}: only an ITR image tower runs on onnxruntime"
    model = getattr(scorer, "model", None)
    if model is None or not (hasattr(model, "encode_image") or hasattr(model, "get_image_features")):
        return f"model {scorer.spec!r} has no torch image tower to export"
    from studio.models.gpu import is_cuda

    device = str(getattr(scorer, "device", "cpu"))
    if device != "cpu" and not is_cuda(device):
        return f"model {scorer.spec!r} is on {device}: onnxruntime scoring runs on the CPU or a CUDA GPU"
    return None


def onnxruntime_missing() -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec("onnxruntime") is None
    except (ImportError, ValueError):
        return True


def _files(scorer: Any, folder: Path) -> tuple[Path, Path]:
    stem = f"{scorer.weights_sha256[:32]}-{fp32_identity(scorer)}"  # one fp32 graph for the CPU and CUDA
    return folder / f"{stem}.onnx", folder / f"{stem}.json"


def cached_tower(scorer: Any, folder: str | os.PathLike | None = None, threads: int | None = None) -> Any:
    """The onnx_backend scorer of `scorer`'s image tower, exported into `folder` on first use (later calls load
    it, its sha256 checked). A file that fails its check or does not load is exported again. The session runs
    where the scorer does (a CUDA scorer: onnxruntime's CUDA provider)."""
    from studio.models import onnx_backend

    device = str(getattr(scorer, "device", "cpu"))
    device = None if device == "cpu" else device

    folder = Path(folder) if folder is not None else onnx_cache_dir()
    graph, meta = _files(scorer, folder)
    if graph.is_file() and meta.is_file():
        try:
            field = json.loads(meta.read_text())
            tower = onnx_backend.load(
                graph,
                expect_sha256=field["sha256"],
                expect_external=field.get("external", {}),
                threads=threads,
                device=device,
            )
            if tower.weights_sha256 == scorer.weights_sha256:
                return tower
        except (OSError, ValueError, KeyError, TypeError, ModelLoadError):
            pass  # a stale or damaged export: made again below
    from studio.models.onnx_export import export_image_tower

    folder.mkdir(parents=True, exist_ok=True)
    field = export_image_tower(scorer, graph)
    write_bytes_atomic(meta, json.dumps(field, sort_keys=True).encode())
    return onnx_backend.load(
        graph,
        expect_sha256=field["sha256"],
        expect_external=field.get("external", {}),
        threads=threads,
        device=device,
    )


def with_backend(
    scorer: Any,
    backend: str = "auto",
    *,
    folder: str | os.PathLike | None = None,
    threads: int | None = None,
) -> Any:
    """The scorer to score with: `scorer` itself (torch), or wrapped so its image tower runs on onnxruntime.

    auto: onnxruntime where it is installed and the model is an ITR model with a torch image tower, on the CPU or
    on a GPU this onnxruntime has the CUDA provider for; torch otherwise (VQA, a GPU without onnxruntime-gpu, the
    light install). onnx: the same, but OnnxScoringError when it cannot be.
    threads: onnxruntime's intra-op threads (None: torch's current count, so both back ends use the same cores)."""
    if backend not in SCORING_BACKENDS:
        raise OnnxScoringError(f"backend must be one of {', '.join(SCORING_BACKENDS)}, not {backend!r}")
    if backend == "torch" or isinstance(scorer, OnnxTowerScorer):
        return scorer
    why = _exportable(scorer)
    if why is None and onnxruntime_missing():
        why = "onnxruntime is not installed (pip install 'state-studio[onnx]')"
    if why is None:
        why = _provider_problem(str(getattr(scorer, "device", "cpu")))
    if why is not None:
        if backend == "onnx":
            raise OnnxScoringError(f"--backend onnx: {why}; use --backend torch")
        return scorer
    if threads is None:
        import torch

        threads = torch.get_num_threads()
    graph, _ = _files(scorer, Path(folder) if folder is not None else onnx_cache_dir())
    try:
        tower = cached_tower(scorer, folder, threads)
    except (ModelLoadError, OSError, RuntimeError) as err:
        if backend == "onnx":
            raise
        # auto: scoring still works, on torch; say why once rather than fail a run that torch can do
        warnings.warn(
            f"scoring {scorer.spec} through torch: onnxruntime could not take its tower ({err})", stacklevel=2
        )
        return scorer
    return OnnxTowerScorer(scorer, tower, graph)


def backend_of(scorer: Any) -> str:
    """ "onnx" for a scorer whose image tower runs on onnxruntime, else "torch"."""
    return getattr(scorer, "scoring_backend", "torch")
