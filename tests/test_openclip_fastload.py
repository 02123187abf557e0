"""open_clip models built with their random initialisation skipped (a robot's start-up) are the same models, bit
for bit, as open_clip's own path gives from the same checkpoint; a wrong checkpoint still fails as it did."""

from __future__ import annotations

import threading

import numpy as np
import pytest

import studio.models.tiny as tiny_mod
from studio.models import ModelLoadError, openclip_backend
from studio.models.costs import COSTS
from tests.fixtures_models import random_images

#: what the fast load is checked on: every listed architecture, the paper's ViT-B-32 and ImageBind's ViT-H-14
TAGS = {**{a: c.tag for a, c in COSTS.items()}, "ViT-H-14": "laion2b_s32b_b79k"}


def _tensors(model) -> dict:
    """Every parameter and buffer, persistent or not (attention masks, RoPE tables: what a state dict misses)."""
    out = dict(model.named_parameters())
    out.update(model.named_buffers())
    return out


def _assert_same_model(slow, fast, *, texts: bool = True) -> None:
    import torch

    a, b = _tensors(slow.model), _tensors(fast.model)
    assert a.keys() == b.keys()
    differ = [k for k in a if a[k].dtype != b[k].dtype or not torch.equal(a[k], b[k])]
    assert not differ, f"differ after the fast load: {differ[:8]}"
    assert (slow.weights_sha256, slow.backend_info) == (fast.weights_sha256, fast.backend_info)
    assert slow.preprocess_contract() == fast.preprocess_contract()
    imgs = [im.astype(np.float32) / 255.0 for im in random_images(3, size=(64, 80))]
    assert np.array_equal(slow.embed_images(imgs), fast.embed_images(imgs))
    if texts:
        words = ["an open door", "a closed door"]
        assert np.array_equal(slow.embed_texts(words), fast.embed_texts(words))


def _load_tiny(path, skip_init: bool, spec: str = "tiny:itr"):
    return openclip_backend.load(spec, tiny_mod.itr_arch(), str(path), device="cpu", skip_init=skip_init)


def test_tiny_itr_fast_load_is_open_clips_own_model_bit_for_bit(_private_cache):
    path = tiny_mod.build_itr()
    fast = _load_tiny(path, True)
    slow = _load_tiny(path, False)
    assert any(k not in slow.model.state_dict() for k, _ in slow.model.named_buffers()), (
        "no non-persistent buffer"
    )
    _assert_same_model(slow, fast)


def test_the_registry_load_skips_the_random_initialisation(_private_cache):
    """create_scorer takes the fast path: open_clip's init would advance torch's global RNG, the fast build does not."""
    import torch

    from studio.models import create_scorer

    tiny_mod.build_itr()
    torch.manual_seed(123)
    before = torch.random.get_rng_state()
    create_scorer("tiny:itr", device="cpu")
    assert torch.equal(torch.random.get_rng_state(), before)
    _load_tiny(
        tiny_mod.build_itr(), False
    )  # and open_clip's own path does sample (what the check above relies on)
    assert not torch.equal(torch.random.get_rng_state(), before)


def _rewritten_checkpoint(tmp_path, edit):
    """tiny:itr's checkpoint with `edit` applied to its state dict, its arch config beside it."""
    import shutil

    from safetensors.torch import load_file, save_file

    good = tiny_mod.build_itr()
    state = load_file(str(good))
    edit(state)
    bad = tmp_path / good.name
    shutil.copy(good.with_name(f"{tiny_mod.itr_arch()}.json"), tmp_path)
    save_file(state, str(bad))
    return bad


@pytest.mark.parametrize(
    ("edit", "said"),
    [
        (lambda s: s.pop("text_projection"), 'Missing key(s) in state_dict: "text_projection"'),
        (
            lambda s: s.__setitem__("extra.weight", s["text_projection"].clone()),
            'Unexpected key(s) in state_dict: "extra.weight"',
        ),
    ],
    ids=["missing-key", "extra-key"],
)
def test_a_checkpoint_with_missing_or_extra_keys_fails_as_before(tmp_path, _private_cache, edit, said):
    """The fast build never hands out its unset parameters: open_clip's strict load still refuses the file, with the
    same ModelLoadError as open_clip's own path (naming the model and the file; the keys in its cause)."""
    bad = _rewritten_checkpoint(tmp_path, edit)
    spec = f"openclip:{tiny_mod.itr_arch()}/{bad}"
    errors = []
    for skip_init in (False, True):
        with pytest.raises(ModelLoadError) as info:
            _load_tiny(bad, skip_init, spec=spec)
        errors.append(info.value)
    assert str(errors[0]) == str(errors[1])
    assert str(errors[1]).startswith(
        f"model '{spec}': the weights at {bad} were found but cannot be loaded ("
    )
    assert said in str(errors[1].__cause__) and said in str(errors[0].__cause__)


def test_skipping_is_for_this_thread_only_and_only_the_samplers():
    """Inside the block: samplers and torch.nn.init's random initialisers leave the tensor as it was, while fills,
    arithmetic and factories (what non-persistent buffers are made of) run. Another thread samples as usual."""
    import torch

    entered, sampled = threading.Event(), threading.Event()
    other: dict = {}

    def elsewhere():
        entered.wait(10)
        other["t"] = torch.zeros(64).uniform_(1.0, 2.0)
        other["init"] = torch.nn.init.normal_(torch.zeros(64), mean=5.0)
        sampled.set()

    thread = threading.Thread(target=elsewhere)
    thread.start()
    with openclip_backend.skipped_random_init():
        entered.set()
        assert sampled.wait(10)
        t = torch.zeros(8)
        assert torch.equal(t.uniform_(1.0, 2.0), torch.zeros(8)) and torch.equal(t.normal_(), torch.zeros(8))
        assert torch.equal(torch.nn.init.kaiming_uniform_(t.view(2, 4)), torch.zeros(2, 4))
        assert torch.equal(torch.nn.init.trunc_normal_(t), torch.zeros(8))
        mask = torch.empty(3, 3).fill_(float("-inf")).triu_(1)
        assert mask[0, 1] == float("-inf") and mask[1, 0] == 0
        assert torch.equal(torch.nn.init.ones_(torch.zeros(2)), torch.ones(2))
    thread.join(10)
    assert bool((other["t"] >= 1.0).all()) and float(other["init"].std()) > 0
    assert float(torch.zeros(64).uniform_(1.0, 2.0).min()) >= 1.0  # and after the block, here too


@pytest.fixture(scope="module")
def random_file():
    """An architecture's random checkpoint (studio.models.random_arch), built once into the session's cache."""
    from studio.models import random_arch

    return lambda arch: random_arch.build(arch, TAGS[arch])


@pytest.mark.slow
@pytest.mark.parametrize(
    "arch", [a if a == "MobileCLIP2-S0" else pytest.param(a, marks=pytest.mark.models) for a in TAGS]
)
def test_each_architecture_fast_loads_to_open_clips_own_model_bit_for_bit(arch, _private_cache, random_file):
    """Through `openclip-random:`'s own loader arguments (the tag's preprocessing, MobileCLIP re-parameterised, the
    sha256 of the file): every tensor and the embeddings of a few images are equal to open_clip's own path."""
    path = random_file(arch)

    def load(skip_init: bool):
        return openclip_backend.load(
            f"openclip-random:{arch}/{TAGS[arch]}",
            arch,
            str(path),
            device="cpu",
            random_weights=True,
            preprocess_tag=TAGS[arch],
            skip_init=skip_init,
        )

    fast = load(True)
    slow = load(False)
    if arch.startswith("MobileCLIP"):
        assert fast.backend_info["reparameterized"] is True
    if arch.startswith("MobileCLIP2-S"):  # FastViT towers (B's is a ViT): their branches fused into one conv
        assert [m for m in fast.model.modules() if getattr(m, "reparam_conv", None) is not None]
    # SigLIP2's tokenizer comes from the Hub: only its image side runs offline
    _assert_same_model(slow, fast, texts=arch != "ViT-B-16-SigLIP2")


@pytest.mark.slow
def test_the_load_bench_prints_slow_and_fast_for_each_architecture(capsys, _private_cache, random_file):
    """`make bench`'s load table: one row per architecture with both paths' seconds (no timing is asserted)."""
    from studio.bench import load

    random_file("MobileCLIP2-S0")
    assert load.main(["--reps", "1", "--only", "MobileCLIP2-S0"]) == 0
    out = capsys.readouterr().out
    assert "open_clip s" in out and "fast s" in out and "RANDOM weights" in out
    row = next(line for line in out.splitlines() if line.startswith("MobileCLIP2-S0"))
    assert len(row.split()) == 7  # arch, params (2 words), slow, fast, saved, ratio
    with pytest.raises(SystemExit):
        load.main(["--only", "No-Such-Arch"])
