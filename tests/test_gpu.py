"""A GPU when there is one (studio.models.gpu): the choices made for CUDA — fp16 autocast, onnxruntime's CUDA
provider, a batch size from free memory — checked as the pure functions they are, on a machine without a GPU
(as CI is). The GPU itself is exercised by the bench's GPU rows (`python -m studio.bench.speed` where one is lent)."""

from __future__ import annotations

import contextlib
import dataclasses
from types import SimpleNamespace

import pytest

from studio.models import gpu
from tests import fixtures_models

tiny_itr = fixtures_models.tiny_itr

GIB = 2**30


@pytest.mark.parametrize(
    ("text", "want"),
    [("cpu", ("cpu", None)), ("cuda", ("cuda", None)), ("cuda:1", ("cuda", 1)), (" CUDA:0 ", ("cuda", 0))],
)
def test_device_strings_parse(text, want):
    assert gpu.parse_device(text) == want


@pytest.mark.parametrize("text", ["gpu", "cuda:", "cuda:x", "cuda 1", "", "cpu:0:1"])
def test_a_malformed_device_is_refused_with_the_forms_it_takes(text):
    with pytest.raises(gpu.DeviceError, match="expected cpu, cuda or cuda:N"):
        gpu.parse_device(text)


def test_batch_size_from_free_memory_is_the_largest_power_of_two_that_fits():
    # 8 GiB free, 50 MiB an image: 0.7 · 8 GiB / 50 MiB = 114 images fit → 64
    assert gpu.batch_for_memory(8 * GIB, 50 * 2**20) == 64
    assert gpu.batch_for_memory(8 * GIB, 50 * 2**20, share=1.0) == 128  # 163 fit
    assert gpu.batch_for_memory(80 * GIB, 2**20) == gpu.MAX_BATCH  # capped
    assert gpu.batch_for_memory(80 * GIB, 2**20, most=100) == 64
    assert gpu.batch_for_memory(10 * 2**20, 50 * 2**20) == 1  # not even one fits in the share: still one
    assert gpu.batch_for_memory(0, 1) == 1
    # monotone in free memory: more memory never gives a smaller batch
    sizes = [gpu.batch_for_memory(f * GIB, 30 * 2**20) for f in range(1, 40)]
    assert sizes == sorted(sizes) and len(set(sizes)) > 3


@pytest.mark.parametrize(
    ("free", "per", "share"), [(GIB, 0, 0.7), (GIB, -5, 0.7), (GIB, 10, 0.0), (GIB, 10, 1.5)]
)
def test_batch_size_refuses_nonsense(free, per, share):
    with pytest.raises(ValueError):
        gpu.batch_for_memory(free, per, share=share)


def test_autocast_is_fp16_on_cuda_and_off_on_the_cpu():
    assert gpu.autocast_dtype("cuda") == gpu.autocast_dtype("cuda:1") == "float16"
    assert gpu.autocast_dtype("cpu") is None and gpu.autocast_dtype("mps") is None
    assert gpu.autocast_dtype("nonsense") is None
    assert isinstance(gpu.autocast_for("cpu"), contextlib.nullcontext)
    assert gpu.precision_info("cpu") == {} and gpu.precision_info("cuda") == {"precision": gpu.FP16_AUTOCAST}


def test_onnxruntime_providers_for_each_device():
    have = ["CUDAExecutionProvider", "CPUExecutionProvider"]
    assert gpu.onnx_providers("cpu", ["CPUExecutionProvider"]) == ["CPUExecutionProvider"]
    assert gpu.onnx_providers("cuda", have) == have
    assert gpu.onnx_provider_options("cuda:1", have) == [{"device_id": 1}, {}]
    assert gpu.onnx_provider_options("cuda", have) == [{"device_id": 0}, {}]
    with pytest.raises(gpu.DeviceError) as err:
        gpu.onnx_providers("cuda", ["CPUExecutionProvider"])
    assert "no CUDAExecutionProvider" in str(err.value) and "onnxruntime-gpu" in str(err.value)
    assert "CPUExecutionProvider" in str(err.value)  # what it has
    with pytest.raises(gpu.DeviceError, match="cpu or cuda only"):
        gpu.onnx_providers("mps", have)


def test_a_cpu_scorer_batches_as_before_and_keeps_its_cache_identity(tiny_itr):
    assert "precision" not in tiny_itr.backend_info  # the CPU's cache entries are the ones every run made

    def never(_):
        raise AssertionError("nothing is measured on the CPU")

    cpu = dataclasses.replace(tiny_itr)
    gpu.measure_memory_batch(cpu, never)
    assert getattr(cpu, "memory_batch", None) is None
    assert gpu.tower_batch(cpu) == cpu.batch_size == 16
    assert gpu.copy_batch(cpu, 16) == 16


def test_a_gpu_memory_batch_sets_the_tower_and_scoring_batches():
    big, small = (
        SimpleNamespace(memory_batch=128, batch_size=64),
        SimpleNamespace(memory_batch=8, batch_size=64),
    )
    assert gpu.tower_batch(big) == 128 and gpu.copy_batch(big, 16) == 128
    assert (
        gpu.tower_batch(small) == 8 and gpu.copy_batch(small, 16) == 16
    )  # never fewer copies than the CPU's


def test_scoring_groups_copies_by_the_memory_batch(tiny_itr, tmp_path):
    from studio.augment import RESIZE_FIRST
    from studio.prompts import Prompt
    from studio.scoring.scores import compute_scores, local_map
    from tests.fixtures_models import random_images

    sizes: list[int] = []

    def recorded(job, batches):
        for batch, out in local_map(job, batches):
            sizes.append(len(batch.copies))
            yield batch, out

    images = [(f"im{i}", im) for i, im in enumerate(random_images(10, seed=3))]
    prompt = [Prompt("a door", 1)]
    plain = compute_scores(tiny_itr, images, prompt, tmp_path / "a", order=RESIZE_FIRST, batch_map=recorded)
    assert sizes == [16, 16, 16, 2]  # 10 images × 5 copies, as every CPU run batches
    sizes.clear()
    on_gpu = dataclasses.replace(tiny_itr)
    on_gpu.model, on_gpu.memory_batch = tiny_itr.model, 32  # what measure_memory_batch sets on a GPU
    wide = compute_scores(on_gpu, images, prompt, tmp_path / "b", order=RESIZE_FIRST, batch_map=recorded)
    assert sizes == [32, 18]
    assert abs(plain.b - wide.b).max() < 1e-5


def test_an_fp16_scorer_has_its_own_cache_identity_and_onnx_keeps_the_fp32_one(tiny_itr):
    from studio.models.onnx_scoring import fp32_identity

    fp16 = dataclasses.replace(tiny_itr, backend_info={**tiny_itr.backend_info, **gpu.precision_info("cuda")})
    assert fp16.cache_identity() != tiny_itr.cache_identity()
    assert fp32_identity(fp16) == fp32_identity(tiny_itr) == tiny_itr.cache_identity()


def test_onnx_scoring_on_cuda_without_the_cuda_provider(tiny_itr, tmp_path):
    pytest.importorskip("onnxruntime")
    import onnxruntime as ort

    if "CUDAExecutionProvider" in ort.get_available_providers():
        pytest.skip("this onnxruntime has the CUDA provider: the bench's GPU rows run it")
    from studio.models.onnx_scoring import OnnxScoringError, with_backend

    # the scorer's device label is what with_backend reads; the model itself is never run here
    on_gpu = dataclasses.replace(tiny_itr, device="cuda")
    on_gpu.model = tiny_itr.model
    with pytest.raises(OnnxScoringError, match="no CUDAExecutionProvider.*onnxruntime-gpu"):
        with_backend(on_gpu, "onnx", folder=tmp_path / "onnx")
    assert with_backend(on_gpu, "auto", folder=tmp_path / "onnx") is on_gpu  # auto: torch on the GPU
    assert not (tmp_path / "onnx").exists()  # refused before any export
