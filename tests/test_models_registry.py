"""The backend registry: a backend is one entry, read by the parser, the factory, the weights status, the spec-form
message, `studio models` and the Model tab; `studio models` and a torch-free runtime import no torch."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import studio.models as models
from studio.models import (
    Backend,
    Known,
    MissingLibraryError,
    MissingWeightsError,
    Registry,
    SpecError,
    create_scorer,
    parse_spec,
)
from studio.models.openclip_tags import KNOWN as OPENCLIP_TAGS
from tests import fixtures_models

tiny_itr = fixtures_models.tiny_itr  # the session-wide tiny model (pytest finds fixtures by their name here)

REPO = Path(__file__).resolve().parents[1]

# Hooks of the test backend below (the registry imports "module:function" strings when it needs them; that may
# be a second copy of this module, so the hooks keep no state).


def _echo_load(spec, device=None):
    return ("a scorer for", str(spec), spec.kind, device)


def _never_load(spec, device=None):
    raise AssertionError("the loader must not run when a required module is missing")


def _echo_locate(spec):
    if spec.target == "missing":
        raise MissingWeightsError(str(spec), "echo", ["/nowhere/echo"], ["make some"])
    return f"/weights/{spec.target}"


ECHO = Backend(
    name="echo",
    kind="vqa",
    load="tests.test_models_registry:_echo_load",
    locate="tests.test_models_registry:_echo_locate",
    forms=(("echo:NAME", "a test backend that loads nothing"),),
    known=(Known("echo:here", "nothing", "nothing"), Known("echo:missing", "nothing", "nothing")),
    check=lambda target: "echo names have no spaces" if " " in target else None,
    requires=("json",),
)


@pytest.fixture
def with_echo(monkeypatch):
    """The real registry plus one more entry, for this test only."""
    registry = Registry(list(models.BACKENDS))
    registry.register(ECHO)
    monkeypatch.setattr(models, "BACKENDS", registry)
    return registry


def test_one_entry_is_all_a_backend_needs(with_echo):
    from studio.app import model_panel

    assert parse_spec("echo:here").kind == "vqa" and parse_spec("ECHO: here ").target == "here"
    assert create_scorer("echo:here", device="cpu") == ("a scorer for", "echo:here", "vqa", "cpu")
    assert models.weights_status("echo:here") == (True, "/weights/here")
    assert models.weights_status("echo:missing") == (False, "missing; looked for: /nowhere/echo")
    rows = {k.spec: k for k in models.known_specs()}
    assert rows["echo:here"].available and not rows["echo:missing"].available
    assert rows["echo:here"].kind == "vqa" and "tiny:itr" in rows  # the built-in entries are still there
    assert ("echo:NAME", "a test backend that loads nothing") in models.spec_forms()
    assert "echo:here" in model_panel.catalogue()
    with pytest.raises(SpecError, match="echo names have no spaces") as info:
        parse_spec("echo:two words")
    assert "echo:NAME" in str(info.value) and "openclip:ARCH/PRETRAINED" in str(info.value)


def test_the_built_in_entries_keep_their_specs():
    names = [b.name for b in models.BACKENDS]
    assert names == ["openclip", "hf-clip", "hf-vqa", "hf-blip2", "hf-vlm", "openclip-random", "tiny", "onnx"]
    listed = [k.spec for k in models.catalogue()]
    paper = [
        "openclip:ViT-B-32/openai",
        "openclip:ViT-H-14/laion2b_s32b_b79k",
        "hf-clip:openai/clip-vit-base-patch32",
        "hf-vqa:Salesforce/blip-vqa-base",
        "hf-blip2:Salesforce/blip2-opt-2.7b",
        "tiny:itr",
        "tiny:vqa",
    ]
    assert [s for s in listed if s in paper] == paper  # the paper's four and the tiny models, in order
    assert listed[:2] == paper[:2] and listed[-2:] == paper[-2:]
    with pytest.raises(SpecError, match="tiny models are tiny:itr and tiny:vqa"):
        parse_spec("tiny:big")


@pytest.mark.parametrize(
    "change, match",
    [
        ({"kind": "segmentation"}, "kind must be one of"),
        ({"kind": {"a": "itr", "b": "depth"}}, "kind must be one of"),
        ({"name": "Echo"}, "lower-case prefix"),
        ({"name": "ec:ho"}, "without ':'"),
        ({"load": "tests.test_models_registry._echo_load"}, "must read 'module:function'"),
    ],
)
def test_a_malformed_entry_is_refused_when_declared(change, match):
    fields = dict(
        name="echo", kind="itr", load="m:f", locate="m:g", forms=(("echo:X", "x"),), requires=("json",)
    )
    with pytest.raises(ValueError, match=match):
        Backend(**{**fields, **change})


def test_a_name_registers_once(with_echo):
    with pytest.raises(ValueError, match="'echo' is registered already"):
        models.register(ECHO)
    assert models.register(ECHO, replace=True) is ECHO


def test_a_missing_library_is_said_before_loading(monkeypatch):
    needs = ("json", "no_such_module_for_studio")
    registry = Registry([Backend(**{**ECHO.__dict__, "requires": needs, "load": f"{__name__}:_never_load"})])
    monkeypatch.setattr(models, "BACKENDS", registry)
    with pytest.raises(MissingLibraryError) as info:
        create_scorer("echo:here")
    assert str(info.value) == (
        "model 'echo:here' needs the Python package 'no_such_module_for_studio', which is not installed here. "
        "Install the 'torch' extra: pip install 'state-studio[torch]' (it brings torch, torchvision, open_clip "
        "and transformers; see the README's robot installs). The light way, without torch: export the recognizer "
        "with its image tower as ONNX where torch is installed (`studio export PROJECT -o FILE.json --onnx`), copy "
        "FILE.json and FILE.onnx to the robot and install pip install 'state-studio[onnx]'"
    )
    assert isinstance(info.value, RuntimeError) and not isinstance(info.value, ImportError)


# ---------------------------------------------------------------------------------------------- static open_clip table


def test_the_static_open_clip_table_matches_open_clips_registry():
    from open_clip.pretrained import get_pretrained_cfg, list_pretrained_tags_by_model

    for (arch, tag), row in OPENCLIP_TAGS.items():
        assert tag in list_pretrained_tags_by_model(arch), f"open_clip has no {arch}/{tag}"
        cfg = get_pretrained_cfg(arch, tag)
        assert {k: cfg.get(k, "") for k in row} == row, f"{arch}/{tag} drifted from open_clip"
        assert set(row) == {"hf_hub", "url"}


def test_every_listed_open_clip_spec_is_in_the_static_table():
    for row in models.catalogue():
        ms = parse_spec(row.spec)
        if ms.backend == "openclip":
            arch, _, tag = ms.target.partition("/")
            assert (arch, tag) in OPENCLIP_TAGS, f"{row.spec}: add it to studio.models.openclip_tags.KNOWN"


# ---------------------------------------------------------------------------------------------- no torch at start-up


BLOCK_TORCH = r"""
import sys
BLOCKED = {"torch", "torchvision", "open_clip", "transformers"}

class Absent:
    '''Behave as if the [torch] extra was never installed: the import system's own error for a missing module.'''
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, Absent())
"""


def _child(code: str, *args: str) -> subprocess.CompletedProcess:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    return subprocess.run(
        [sys.executable, "-c", code, *args], capture_output=True, text=True, env=env, cwd=REPO, timeout=300
    )


LIST_MODELS = r"""
import contextlib, io, json, sys
from studio.cli import main
out = io.StringIO()
with contextlib.redirect_stdout(out):
    rc = main(["models", "--json"])
libs = sorted({m.split(".")[0] for m in sys.modules} & {"torch", "torchvision", "open_clip", "transformers", "huggingface_hub"})
print("RESULT " + json.dumps({"rc": rc, "rows": json.loads(out.getvalue()), "libs": libs}))
"""


def _result(proc: subprocess.CompletedProcess) -> dict:
    assert proc.returncode == 0, proc.stderr[-3000:]
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert line, proc.stdout[-2000:] + proc.stderr[-2000:]
    return json.loads(line[-1][len("RESULT ") :])


def test_studio_models_imports_no_model_library():
    got = _result(_child(LIST_MODELS))
    assert got["rc"] == 0 and got["libs"] == []
    specs = {r["spec"]: r for r in got["rows"]}
    assert "openclip:ViT-B-32/openai" in specs and specs["tiny:itr"]["available"]


def test_studio_models_answers_where_torch_is_not_installed(tmp_path):
    folder = tmp_path / "models" / "openclip" / "ViT-B-32" / "openai"
    folder.mkdir(parents=True)
    (folder / "open_clip_model.safetensors").write_bytes(b"not really weights")
    env_code = f"import os; os.environ['STUDIO_MODELS'] = {str(tmp_path / 'models')!r}\n"
    got = _result(_child(BLOCK_TORCH + env_code + LIST_MODELS))
    assert got["libs"] == []
    specs = {r["spec"]: r for r in got["rows"]}
    assert specs["openclip:ViT-B-32/openai"]["available"]
    assert specs["openclip:ViT-B-32/openai"]["where"] == str(folder / "open_clip_model.safetensors")
    assert not specs["openclip:ViT-H-14/laion2b_s32b_b79k"]["available"]


PREDICT_WITHOUT_TORCH = r"""
import json
from studio.runtime import Recognizer
from studio.models import MissingLibraryError
try:
    Recognizer.load(sys.argv[1], device="cpu")
except MissingLibraryError as err:
    print("RESULT " + json.dumps({"error": str(err), "module": err.module}))
from studio.cli import main
sys.exit(main(["predict", sys.argv[1], sys.argv[2]]))
"""


def test_a_torch_model_without_torch_is_a_clear_error(tmp_path, tiny_itr):
    import cv2

    from studio import recognizer as rec
    from studio.prompts import expand
    from studio.tuning import freeze

    prompts = expand(["[open, closed] door"])
    doc = freeze.build(
        kind="itr",
        prompts=prompts,
        weights=np.ones(len(prompts)),
        states=("open", "closed"),
        spec=tiny_itr.spec,
        weights_sha256=tiny_itr.weights_sha256,
        preprocess=tiny_itr.preprocess_contract(),
        card=freeze.model_card(spec=tiny_itr.spec, setting="all", project="door"),
        text_embeddings=tiny_itr.embed_texts([p.text for p in prompts]),
        n_rand=2,
    )
    path = rec.save(doc, tmp_path / "door.json")
    image = tmp_path / "frame.png"
    cv2.imwrite(str(image), np.full((24, 32, 3), 128, np.uint8))
    proc = _child(BLOCK_TORCH + PREDICT_WITHOUT_TORCH, str(path), str(image))
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    assert line, proc.stdout[-2000:] + proc.stderr[-3000:]
    got = json.loads(line[0][len("RESULT ") :])
    assert got["module"] == "torch"
    assert got["error"].startswith(
        "model 'tiny:itr' needs the Python package 'torch', which is not installed"
    )
    assert "pip install 'state-studio[torch]'" in got["error"]
    assert "`studio export PROJECT -o FILE.json --onnx`" in got["error"]  # the light way, named
    # the CLI says the same in one line, exit status 2, no traceback
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    assert proc.stderr.strip().startswith("studio: error: model 'tiny:itr' needs the Python package 'torch'")


# ---------------------------------------------------------------------------------------------- the hub cache by hand


def test_the_hub_cache_lookup_agrees_with_huggingface_hub(tmp_path, monkeypatch):
    from huggingface_hub import try_to_load_from_cache

    from studio.models.weights import _hf_cached_file

    monkeypatch.setenv("HF_HUB_CACHE", str(tmp_path))
    commit = "0123456789abcdef0123456789abcdef01234567"
    repo = tmp_path / "models--timm--vit_base_patch32_clip_224.openai"
    (repo / "refs").mkdir(parents=True)
    (repo / "refs" / "main").write_text(commit)
    (repo / "snapshots" / commit).mkdir(parents=True)
    (repo / "snapshots" / commit / "open_clip_model.safetensors").write_bytes(b"weights")
    cases = [
        ("timm/vit_base_patch32_clip_224.openai", "open_clip_model.safetensors", "main"),
        ("timm/vit_base_patch32_clip_224.openai", "open_clip_model.safetensors", commit),
        ("timm/vit_base_patch32_clip_224.openai", "open_clip_pytorch_model.bin", "main"),
        ("timm/vit_base_patch32_clip_224.openai", "open_clip_model.safetensors", "v2"),
        ("laion/CLIP-ViT-H-14-laion2B-s32B-b79K", "open_clip_model.safetensors", "main"),
    ]
    for repo_id, name, revision in cases:
        theirs = try_to_load_from_cache(repo_id, name, cache_dir=str(tmp_path), revision=revision)
        want = Path(theirs) if isinstance(theirs, str) else None
        assert _hf_cached_file(repo_id, name, revision) == want, (repo_id, name, revision)
    assert _hf_cached_file("timm/vit_base_patch32_clip_224.openai", "open_clip_model.safetensors") is not None
    assert _hf_cached_file("../etc", "passwd") is None and _hf_cached_file("no-slash", "x") is None


@pytest.mark.slow
def test_the_start_up_bench_prints_its_table(capsys):
    from studio.bench import startup

    assert startup.main(["--reps", "1"]) == 0
    out = capsys.readouterr().out
    for row in ("studio --help (the floor)", "studio models", "import torch"):
        assert row in out
    assert "`studio models` answers in " in out and ("is met" in out or "is MISSED" in out)
