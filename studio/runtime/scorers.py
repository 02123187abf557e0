"""The model a loaded recognizer runs on, and the checks that it is the one the recognizer was tuned with.

One loaded model per (spec, device) in the process, so several recognizers of one model hold one copy of it; the
ONNX image tower beside a file when asked for (or when torch is missing). Weights named by path are checked
against the recorded sha256 before a model library opens them, and a loaded scorer's kind, weights and
preprocessing against the file's, so a prediction never silently runs on other weights than tuning did.
"""

from __future__ import annotations

import json
import os
import stat
import threading
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from studio.recognizer.format import RecognizerError

_SCORERS: dict[tuple[str, str | None], Any] = {}
_SCORERS_LOCK = threading.Lock()  # guards _SCORERS and _KEY_LOCKS only, never held while a model loads
_KEY_LOCKS: dict[tuple[str, str | None], threading.Lock] = {}


def _key_lock(key: tuple[str, str | None]) -> threading.Lock:
    with _SCORERS_LOCK:
        return _KEY_LOCKS.setdefault(key, threading.Lock())


def shared_scorer(spec: str, device: str | None = None) -> Any:
    """One loaded model per (spec, device) in this process: three recognizers of one model hold one copy of it.

    One lock per model: two threads asking for the same model load it once, while a model that is downloading
    (minutes) never holds up a thread that wants another one."""
    key = (spec, device)
    with _key_lock(key):
        with _SCORERS_LOCK:
            if key in _SCORERS:
                return _SCORERS[key]
        from studio.models import create_scorer

        scorer = create_scorer(spec, device=device)
        with _SCORERS_LOCK:
            return _SCORERS.setdefault(key, scorer)


def _check_local_weights(spec: str, want: str, allow_mismatch: bool) -> None:
    """A recognizer may come from anywhere, and its spec may name weights by path (openclip:ARCH/FILE,
    hf-*:DIR): refuse a missing or special file, and weights whose sha256 is not the recorded one, before a model
    library opens them."""
    from studio.models.weights import CHECKPOINT_SUFFIXES, sha256_weights

    backend, _, target = spec.partition(":")
    if backend == "openclip":
        target = target.partition("/")[2]
        if "/" not in target:
            return  # a pretrained tag, not a path
    elif not (backend.startswith("hf-") and target.startswith(("/", ".", "~"))):
        return
    path = Path(target).expanduser()
    if not path.exists():
        raise RecognizerError(f"model spec {spec!r} names {path}: no such file or folder")
    files = [path] if not path.is_dir() else [p for p in path.iterdir() if p.suffix in CHECKPOINT_SUFFIXES]
    for f in files:
        if not f.is_dir() and not stat.S_ISREG(os.stat(f).st_mode):
            raise RecognizerError(f"model spec {spec!r}: {f} is not a regular file")
    if allow_mismatch or (backend == "openclip") == path.is_dir():
        return  # an open_clip folder's checkpoint, or a file for hf-*: the loader finds or refuses it
    try:
        have = sha256_weights(path)
    except OSError as err:
        raise RecognizerError(f"model spec {spec!r}: {path} cannot be read ({err})") from None
    if have != want:
        raise RecognizerError(
            f"the weights {path} named by model spec {spec!r} have sha256 {have[:12]}…, but the recognizer was "
            f"tuned with weights {want[:12]}… ('model.weights_sha256'); nothing was loaded. Use the same weights, "
            "or pass allow_weights_mismatch=True (`studio predict --allow-weights-mismatch`) to load them anyway"
        )


BACKENDS = ("torch", "onnx")


def _torch_missing() -> bool:
    import importlib.util

    try:
        return importlib.util.find_spec("torch") is None
    except (ImportError, ValueError):  # a blocked or half-removed torch counts as missing
        return True


def scorer_for(
    doc: Mapping[str, Any],
    device: str | None = None,
    backend: str | None = None,
    folder: str | os.PathLike | None = None,
    *,
    allow_weights_mismatch: bool = False,
    threads: int | None = None,
    trust_onnx: bool = False,
) -> Any:
    """The scorer a (migrated) recognizer document runs on: its model through torch, or its ONNX tower.

    threads: intra-op threads (None: the libraries' defaults); see `apply_threads`. trust_onnx: run an ONNX tower
    whose operators are outside the exported towers' allowlist (studio.models.onnx_ops)."""
    if backend not in (None, *BACKENDS):
        raise RecognizerError(
            f"backend must be one of {', '.join(BACKENDS)} (or None to choose), not {backend!r}"
        )
    if threads is not None and thread_count_problem(threads):
        # checked before any library sees it: torch and OpenCV segfault asked for 100 000 threads
        raise RecognizerError(
            f"threads must be a count from 1 to {MAX_THREADS} (None or 0: the libraries' defaults), not {threads!r}"
        )
    has_onnx = doc.get("onnx") is not None
    if backend == "onnx" or (backend is None and has_onnx and _torch_missing()):
        _opencv_threads(threads)
        if not has_onnx:
            raise RecognizerError(
                "backend 'onnx' needs an ONNX image tower, and this recognizer has none ('onnx' field): export it "
                "with `studio export PROJECT -o FILE.json --onnx` (ITR recognizers of a resize-first order: resize-then-shift or reduce-resize-then-shift)"
            )
        path = Path(folder or ".") / doc["onnx"]["file"]
        key = (f"onnx:{path.resolve()}|{doc['onnx']['sha256']}|threads={threads}|trust={trust_onnx}", device)
        with _key_lock(key):
            with _SCORERS_LOCK:
                if key in _SCORERS:
                    return _SCORERS[key]
            from studio.models import BACKENDS as _registry
            from studio.models import MissingLibraryError, onnx_backend
            from studio.models.gpu import DeviceError

            missing = _registry["onnx"].missing_module()
            if missing:
                raise MissingLibraryError(f"onnx:{path}", missing, "onnx")
            try:
                scorer = onnx_backend.load(
                    path,
                    expect_sha256=doc["onnx"]["sha256"],
                    expect_external=doc["onnx"].get("external", {}),
                    threads=threads,
                    trust_onnx=trust_onnx,
                    device=device,
                )
            except (OSError, RuntimeError, DeviceError) as err:  # DeviceError: no CUDA provider here
                raise RecognizerError(str(err)) from None
            with _SCORERS_LOCK:
                return _SCORERS.setdefault(key, scorer)
    _check_local_weights(doc["model"]["spec"], doc["model"]["weights_sha256"], allow_weights_mismatch)
    apply_threads(threads)
    return shared_scorer(doc["model"]["spec"], device)


#: The most intra-op threads a node or `studio predict` accepts: far above any robot's cores, far below what
#: crashes the libraries (torch and OpenCV segfault creating 100 000 threads).
MAX_THREADS = 1024


def thread_count_problem(threads: Any, name: str = "threads") -> str | None:
    """Why `threads` is not a whole number in 0..MAX_THREADS (0: the libraries' defaults), or None."""
    if isinstance(threads, bool) or not isinstance(threads, int) or not 0 <= threads <= MAX_THREADS:
        return f"{name} must be a whole number from 0 (the libraries' defaults) to {MAX_THREADS}, not {threads!r}"
    return None


def _opencv_threads(threads: int | None) -> None:
    """OpenCV resizes the copies in its own pool, which spins too; process-wide like torch's."""
    if threads:
        import cv2

        cv2.setNumThreads(int(threads))


def apply_threads(threads: int | None) -> None:
    """Intra-op threads for torch and OpenCV, process-wide (None: leave the libraries' defaults).

    torch's default pool (one thread per core) spins between the small ops of a robot's per-frame model and keeps
    cores busy for a model that needs a few ms a frame (`python -m studio.bench.node` measures it); the ONNX tower's
    session gets the same count with spinning off (studio.models.onnx_backend). torch.set_num_threads is global:
    the last caller wins, which for one robot process is the node's own setting. Inter-op threads can only be set
    before torch's first parallel work, so they are set to one when still possible and left alone otherwise.
    """
    if threads is not None and thread_count_problem(threads):  # torch and OpenCV segfault at 100 000
        raise ValueError(thread_count_problem(threads))
    if not threads:
        return
    _opencv_threads(threads)
    try:
        import torch
    except (
        ImportError
    ):  # the light install: only OpenCV's pool (the ONNX tower's session takes its own count)
        return

    if torch.get_num_threads() != threads:
        torch.set_num_threads(int(threads))
    try:
        if torch.get_num_interop_threads() != 1:
            torch.set_num_interop_threads(1)
    except RuntimeError:  # torch already ran parallel work in this process: its inter-op pool stays
        pass


def ready_scorer(doc: Mapping[str, Any], scorer: Any = None, **find: Any) -> Any:
    """The scorer a loaded recognizer (discrete or continuous) runs on: the caller's, else the file's own model
    found by scorer_for with `find` (its keyword arguments), then checked against the file (check_scorer) — one
    set-up for both forms."""
    if scorer is None:
        scorer = scorer_for(doc, **find)
    check_scorer(doc, scorer, bool(find.get("allow_weights_mismatch", False)))
    return scorer


def check_scorer(doc: Mapping[str, Any], scorer: Any, allow_weights_mismatch: bool) -> None:
    """Refuse a scorer of another kind, other weights (unless allowed) or other preprocessing than the file's, or
    a VQA file's questions longer than the model's text context: its predictions would not be the tuned ones."""
    if scorer.kind != doc["kind"]:
        raise RecognizerError(
            f"the recognizer is {doc['kind']} but model {scorer.spec!r} is {scorer.kind}; load it with its own model "
            f"({doc['model']['spec']!r})"
        )
    want, have = doc["model"]["weights_sha256"], scorer.weights_sha256
    if want != have and not allow_weights_mismatch:
        raise RecognizerError(
            f"the weights of model {doc['model']['spec']!r} here have sha256 {have[:12]}…, but the recognizer was "
            f"tuned with weights {want[:12]}… ('model.weights_sha256'). Its prompt weights belong to those weights: "
            "install the same weights, or re-tune and export with these, or pass allow_weights_mismatch=True "
            "(`studio predict --allow-weights-mismatch`) to predict anyway"
        )
    have_pre = json.loads(json.dumps(scorer.preprocess_contract(doc["preprocess"]["order"])))
    if have_pre != doc["preprocess"]:
        changed = sorted(
            k for k in set(have_pre) | set(doc["preprocess"]) if have_pre.get(k) != doc["preprocess"].get(k)
        )
        raise RecognizerError(
            f"model {doc['model']['spec']!r} here preprocesses images differently from the tuning run (field "
            f"'preprocess', keys {', '.join(changed)}); predictions would not match the tuned scores — re-export "
            "the recognizer with this version of State Studio"
        )
    if doc["kind"] == "vqa":  # an ITR file holds only a folded direction: no text reaches the model here
        from studio.models.base import check_text_context

        check_text_context(
            scorer,
            [p["text"] for p in doc["prompts"]],
            "question",
            fix="Its answers would not be the tuned ones: re-tune with shorter questions; nothing was loaded",
            error=RecognizerError,
        )
