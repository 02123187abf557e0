"""What a scorer does differently on a GPU: fp16 autocast for the image tower, onnxruntime's CUDA provider, and a
batch size taken from the GPU's free memory.

Why a module of its own: CI and most machines here have no GPU, so every choice is a pure function of what it is
given (a device string, onnxruntime's provider list, free and per-image bytes) and tested without one; only
`measured_image_bytes` and `cuda_batch_size` touch a real GPU, and the bench's GPU rows run them where one is lent.

Precision: on CUDA the image tower runs under `torch.autocast(float16)` (tensor cores; half the activation memory).
Its embeddings differ from fp32 in the third or fourth decimal, so a CUDA scorer's cache identity names the precision
(`backend_info["precision"]`): an fp16 score never reads or overwrites a CPU run's fp32 entry. On the CPU nothing
changes (fp32, no autocast, the cache identity as before).
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Callable, Sequence
from typing import Any

#: written into backend_info (and so the cache identity) of a scorer whose image tower runs under fp16 autocast
FP16_AUTOCAST = "fp16-autocast"

#: the share of the free GPU memory a batch may take: the rest is for the allocator's fragmentation, the text
#: tower and whatever else shares the GPU
MEMORY_SHARE = 0.7
MAX_BATCH = 512

_DEVICE = re.compile(r"^(cpu|cuda|mps)(?::(\d+))?$")


class DeviceError(ValueError):
    """A device string or back end this machine cannot serve; the message names what is missing."""


def parse_device(device: str) -> tuple[str, int | None]:
    """'cpu' → ('cpu', None), 'cuda' → ('cuda', None), 'cuda:1' → ('cuda', 1); anything else is refused."""
    m = _DEVICE.match(str(device).strip().lower())
    if not m:
        raise DeviceError(f"device {device!r}: expected cpu, cuda or cuda:N (N the GPU's index)")
    return m.group(1), None if m.group(2) is None else int(m.group(2))


def is_cuda(device: Any) -> bool:
    """Whether a scorer on `device` runs on an NVIDIA GPU (a malformed string is not one). Called on every
    batch: the CPU's answer costs one string comparison."""
    text = str(device)
    if text == "cpu" or not text.strip().lower().startswith("cuda"):
        return False
    try:
        return parse_device(text)[0] == "cuda"
    except DeviceError:
        return False


def autocast_dtype(device: Any) -> str | None:
    """The dtype the image tower's autocast uses on `device` ('float16' on CUDA), None where it runs in fp32."""
    return "float16" if is_cuda(device) else None


def autocast_for(device: Any) -> contextlib.AbstractContextManager:
    """torch.autocast(cuda, float16) around an image-tower forward on CUDA; a no-op context on the CPU."""
    dtype = autocast_dtype(device)
    if dtype is None:
        return contextlib.nullcontext()
    import torch

    return torch.autocast(device_type="cuda", dtype=getattr(torch, dtype))


def precision_info(device: Any) -> dict[str, str]:
    """What to add to a scorer's backend_info on `device`: {} on the CPU (its cache identity unchanged)."""
    return {"precision": FP16_AUTOCAST} if autocast_dtype(device) else {}


def onnx_providers(device: Any, available: Sequence[str]) -> list[str]:
    """The onnxruntime execution providers for `device`, given onnxruntime's `get_available_providers()`.

    CPU: the CPU provider. CUDA: the CUDA provider first (with the CPU's for the few operators it lacks), or
    DeviceError when this onnxruntime has no CUDA provider (the CPU-only wheel is installed)."""
    kind = parse_device(str(device))[0]
    if kind == "cpu":
        return ["CPUExecutionProvider"]
    if kind != "cuda":
        raise DeviceError(f"device {device!r}: onnxruntime here runs on cpu or cuda only")
    if "CUDAExecutionProvider" not in available:
        raise DeviceError(
            f"device {device!r}: this onnxruntime has no CUDAExecutionProvider (it offers "
            f"{', '.join(available) or 'none'}); install onnxruntime-gpu in place of onnxruntime, or use "
            "--device cpu / --backend torch"
        )
    return ["CUDAExecutionProvider", "CPUExecutionProvider"]


def onnx_provider_options(device: Any, providers: Sequence[str]) -> list[dict[str, Any]]:
    """onnxruntime's per-provider options beside `onnx_providers`: the GPU's index for CUDA."""
    _, index = parse_device(str(device))
    return [{"device_id": index or 0} if p == "CUDAExecutionProvider" else {} for p in providers]


def batch_for_memory(
    free_bytes: int, per_image_bytes: int, *, share: float = MEMORY_SHARE, most: int = MAX_BATCH
) -> int:
    """The largest power-of-two batch whose activations fit in `share` of the free memory, from 1 to `most`.

    A power of two: the GPU kernels are tuned for them, and a batch size that moves with every byte of free memory
    would make two runs batch differently for no gain. At least 1 (a GPU that holds the model holds one image)."""
    if per_image_bytes <= 0:
        raise ValueError(f"per_image_bytes must be positive, got {per_image_bytes}")
    if not 0 < share <= 1:
        raise ValueError(f"share must lie in (0, 1], got {share}")
    fits = int(max(0, free_bytes) * share) // int(per_image_bytes)
    n = 1
    while n * 2 <= min(fits, most):
        n *= 2
    return n


def measured_image_bytes(forward: Callable[[Any], Any], make_batch: Callable[[int], Any], device: str) -> int:
    """The GPU memory one more image takes in `forward`: the peak at batch 4 less the peak at batch 2, halved.

    Measured, not estimated: activation memory depends on the architecture, the attention kernel and autocast,
    and a second forward on the GPU costs milliseconds."""
    import torch

    # warm-up: the kernels' workspaces and the allocator's first blocks are not per image
    forward(make_batch(1))
    peaks = []
    for n in (2, 4):
        torch.cuda.synchronize(device)
        torch.cuda.reset_peak_memory_stats(device)
        base = torch.cuda.memory_allocated(device)
        forward(make_batch(n))
        torch.cuda.synchronize(device)
        peaks.append(torch.cuda.max_memory_allocated(device) - base)
    per_image = (peaks[1] - peaks[0]) // 2
    # a peak that did not grow (a cached workspace reused): the whole 4-image peak over 4, the safe side
    return int(per_image) if per_image > 0 else max(1, peaks[1] // 4)


def cuda_batch_size(forward: Callable[[Any], Any], make_batch: Callable[[int], Any], device: str) -> int:
    """The batch size for `forward` on this GPU now: its free memory over the measured bytes per image."""
    import torch

    per_image = measured_image_bytes(forward, make_batch, device)
    free, _ = torch.cuda.mem_get_info(device)
    return batch_for_memory(free, per_image)


def measure_memory_batch(scorer: Any, forward: Callable[[Any], Any]) -> None:
    """On CUDA, set `scorer.memory_batch` (the batch its image tower runs and scoring groups copies in) from the
    GPU's free memory, measured once at load on blank inputs of the model's size under autocast; nothing on the
    CPU, where the fixed batch sizes stay."""
    if not is_cuda(getattr(scorer, "device", "cpu")):
        return
    import torch

    device, pre = str(scorer.device), scorer.preprocess
    one = torch.zeros((1, 3, pre.height, pre.width), device=device)
    with torch.inference_mode(), autocast_for(device):
        scorer.memory_batch = cuda_batch_size(
            forward, lambda n: one.expand(n, -1, -1, -1).contiguous(), device
        )


def tower_batch(scorer: Any) -> int:
    """The batch a scorer's image tower runs in: the memory batch on CUDA, else its fixed batch_size."""
    return int(getattr(scorer, "memory_batch", None) or scorer.batch_size)


def copy_batch(scorer: Any, default: int) -> int:
    """How many image copies a scoring batch holds: `default` (studio.scoring.scores.COPY_BATCH, what every CPU
    run and its cache writes have always used), or a GPU's larger memory batch: a GPU idles on 16 copies."""
    return max(int(default), int(getattr(scorer, "memory_batch", None) or 0))
