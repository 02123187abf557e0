"""Small modern ITR models (MobileCLIP2, PE-Core, EVA02, SigLIP2): listed with their cost from a static table that
matches open_clip, built with random weights through the real checkpoint path, and run end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

import studio.models as models
from studio.models.costs import COSTS, cost_of
from tests.test_recognizer import _frame

NEW = ["MobileCLIP2-S0", "MobileCLIP2-S2", "MobileCLIP2-B", "PE-Core-B-16", "EVA02-B-16", "ViT-B-16-SigLIP2"]


def test_the_cost_table_matches_open_clip():
    """Parameter counts, image sizes and tags as open_clip builds them (on the meta device: no weights, fast)."""
    import open_clip

    for arch, c in COSTS.items():
        assert c.tag in open_clip.list_pretrained_tags_by_model(arch), f"{arch}/{c.tag}"
        model = open_clip.create_model(arch, pretrained=None, device="meta")
        total = sum(p.numel() for p in model.parameters())
        image = sum(p.numel() for p in model.visual.parameters())
        assert (image, total) == (c.params_image, c.params_total), arch
        assert tuple(model.visual.image_size) == (c.image_size, c.image_size), arch


def test_studio_models_lists_the_new_models_with_their_cost(capsys):
    from studio.cli import main

    listed = [k.spec for k in models.catalogue()]
    for arch in NEW:
        tag = COSTS[arch].tag
        assert f"openclip:{arch}/{tag}" in listed and f"openclip-random:{arch}/{tag}" in listed
    assert {"hf-vlm:HuggingFaceTB/SmolVLM-256M-Instruct", "hf-vlm:Qwen/Qwen2-VL-2B-Instruct"} <= set(listed)
    assert main(["models", "--json"]) == 0
    rows = {r["spec"]: r for r in json.loads(capsys.readouterr().out)}
    row = rows["openclip:MobileCLIP2-S0/dfndr2b"]
    assert row["cost"]["params_image"] == 11_406_976 and row["kind"] == "itr" and not row["available"]
    assert rows["openclip-random:MobileCLIP2-S0/dfndr2b"]["available"]  # built on first use
    assert rows["tiny:itr"]["cost"] is None
    assert main(["models"]) == 0
    text = capsys.readouterr().out
    assert "cost: 11.4 M image-tower params (74.8 M in all)" in text
    assert "E_ITR uses the cosine" in text  # SigLIP's sigmoid head is not what the objective uses


def test_a_random_spec_needs_arch_and_tag():
    with pytest.raises(models.SpecError, match="openclip-random needs ARCH/TAG"):
        models.parse_spec("openclip-random:MobileCLIP2-S0")
    assert models.parse_spec("openclip-random:EVA02-B-16/merged2b_s8b_b131k").kind == "itr"
    assert cost_of("openclip-random:EVA02-B-16/merged2b_s8b_b131k") is COSTS["EVA02-B-16"]
    assert cost_of("openclip:EVA02-B-16/other") is None


def test_siglip2_without_its_hub_tokenizer_is_a_clear_error_only_when_texts_are_embedded():
    """SigLIP2's tokenizer comes from the Hub: offline, only its image side runs (all a robot's predict needs)."""
    from studio.models import MissingWeightsError
    from studio.models.openclip_backend import _tokenizer

    with pytest.raises(MissingWeightsError) as info:
        _tokenizer("openclip:ViT-B-16-SigLIP2/webli", "ViT-B-16-SigLIP2")
    msg = str(info.value)
    assert (
        "tokenizer of open_clip ViT-B-16-SigLIP2" in msg
        and "huggingface-cli download timm/ViT-B-16-SigLIP2" in msg
    )


#: the architectures that run end to end here (all of COSTS but SigLIP2, whose tokenizer needs the Hub)
BUILDABLE = [arch for arch in COSTS if arch in NEW and arch != "ViT-B-16-SigLIP2"]


def _random_spec(arch: str) -> str:
    return f"openclip-random:{arch}/{COSTS[arch].tag}"


@pytest.fixture(scope="session")
def random_checkpoint():
    """Build an architecture's random checkpoint once per pytest run: into the session's private cache folder
    (tests/conftest.py: a tmp_path_factory folder, STUDIO_CACHE), which every case, and every CLI call they make
    in this process, reads. Up to 1.8 GB each (PE-Core-B-16), so no case rebuilds one another made."""
    from studio.models import random_arch
    from studio.models.weights import cache_root

    built: dict[str, object] = {}

    def build(arch: str):
        if arch not in built:
            built[arch] = random_arch.build(arch, COSTS[arch].tag)
            assert cache_root() in built[arch].parents
        return built[arch]

    return build


@pytest.fixture(scope="module")
def mobileclip(_private_cache, random_checkpoint):
    random_checkpoint("MobileCLIP2-S0")
    return models.create_scorer(_random_spec("MobileCLIP2-S0"), device="cpu")


@pytest.mark.slow
def test_mobileclip_is_reparameterised_and_loads_through_the_checkpoint_path(mobileclip):
    """The real MobileCLIP2-S0 (random weights) from its file: re-parameterised as deployed, same embeddings as
    open_clip's own un-fused model from the same file, the dfndr2b tag's preprocessing, flagged random."""
    import open_clip
    import torch

    from studio.models import random_arch

    path = random_arch.weights_file("MobileCLIP2-S0", "dfndr2b")
    assert path.is_file() and mobileclip.weights_sha256 and mobileclip.random_weights
    assert mobileclip.backend_info["reparameterized"] is True
    fused = [m for m in mobileclip.model.modules() if getattr(m, "reparam_conv", None) is not None]
    assert fused, "no block was re-parameterised"
    c = mobileclip.preprocess_contract()
    assert (c["height"], c["mean"], c["std"]) == (256, [0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    imgs = [_frame(i, i % 2 == 0).astype(np.float32) / 255.0 for i in range(2)]
    ours = mobileclip.embed_images(imgs)
    plain = open_clip.create_model("MobileCLIP2-S0", pretrained=str(path)).eval()
    with torch.inference_mode():
        ref = plain.encode_image(mobileclip.preprocess.batch(imgs))
    ref = (ref / ref.norm(dim=-1, keepdim=True)).numpy()
    np.testing.assert_allclose(ours, ref, atol=2e-4)
    assert np.allclose(np.linalg.norm(mobileclip.embed_texts(["an open door"]), axis=1), 1, atol=1e-5)


def _door_project(tmp_path, spec: str):
    """The fewest images that exercise both states and both splits (2 + 2 in D_opt, 1 + 1 in D_eval, 2 copies each)
    and two ITR pairs ("open door" / "closed door", "a open door" / "a closed door"): the text towers are large."""
    from studio.imageio import encode_png
    from studio.project import PROJECT_FILE, create_project

    src = tmp_path / "src"
    for state, positive in (("open", True), ("closed", False)):
        (src / state).mkdir(parents=True)
        for i in range(3):
            (src / state / f"{i}.png").write_bytes(encode_png(_frame(i, positive)))
    root = create_project(
        tmp_path / "door", template="room", images_from=src, opt_per_state=2, model=spec
    ).root
    data = json.loads((root / PROJECT_FILE).read_text())
    data.setdefault("settings", {})["n_rand"] = 2
    data["templates"]["itr"] = ["{, a} [open, closed] door"]
    (root / PROJECT_FILE).write_text(json.dumps(data))
    return root


# MobileCLIP2-S0, the smallest (7 s, its file built above), runs in `make test`; the others in `make test-models`.
@pytest.mark.slow
@pytest.mark.parametrize(
    "arch", [a if a == "MobileCLIP2-S0" else pytest.param(a, marks=pytest.mark.models) for a in BUILDABLE]
)
def test_each_buildable_architecture_scores_tunes_exports_and_predicts(
    arch, tmp_path, capsys, random_checkpoint
):
    """Each buildable small ITR architecture of the cost table (random weights, the real architecture and its tag's
    preprocessing) scored and tuned by `studio tune`, exported (studio.recognizer.export_project, what `studio
    export` runs, given the scorer so the model loads twice and not three times), and the exported recognizer,
    loaded as a robot loads it (its weights' sha256 checked), predicts on D_eval what tuning's own score matrices
    say; MobileCLIP2-S0 also through `studio export` and `studio predict`. At the smallest scale that still has both
    states in both splits: 6 frames, 2 copies, 4 prompts, a GA of 20 × 5 generations."""
    from studio import recognizer as rec
    from studio.cli import main
    from studio.project import load_project
    from studio.runtime import Recognizer
    from studio.tuning.export import export_project
    from studio.tuning.pipeline import collect
    from studio.tuning.runs import latest_run

    random_checkpoint(arch)
    spec = _random_spec(arch)
    root = _door_project(tmp_path, spec)
    cache = tmp_path / "cache"
    ga = ["--generations", "5", "--population", "20", "--no-progress", "--cache", str(cache)]
    assert main(["tune", str(root), *ga]) == 0
    assert "NOTE" in capsys.readouterr().out  # random weights are said
    project = load_project(root)
    run = latest_run(project, spec)
    assert len(run.prompts) == 4 and len(run.opt_ids) == 4 and sorted(run.eval_labels) == [-1, 1]
    scorer = models.create_scorer(spec, device="cpu")
    doc = export_project(project, setting="opt", scorer=scorer)
    out = rec.save(doc, tmp_path / "door.json")
    assert doc["model"]["spec"] == spec and doc["model_card"]["random_weights"] is True
    assert doc["preprocess"]["height"] == COSTS[arch].image_size
    assert scorer.backend_info.get("reparameterized", False) is arch.startswith("MobileCLIP")  # as deployed
    with pytest.warns(UserWarning, match="random weights"):
        recognizer = Recognizer.load(out, scorer=scorer)  # checks the file's sha256 against the run's
    files = [project.images_dir / f for f in run.eval_ids]
    got = [p.score for p in recognizer.predict_batch(files)]
    d = collect(project, scorer, cache=cache)  # all from the cache tune filled
    np.testing.assert_allclose(got, d.eval.decision_scores(run.weights["opt"])[0], atol=1e-5)
    if arch == "MobileCLIP2-S0":  # the cheapest one also through `studio export` and `studio predict`
        cli = tmp_path / "door-cli.json"
        assert main(["export", str(root), "-o", str(cli)]) == 0
        assert "WARNING" in capsys.readouterr().out
        assert rec.load_document(cli)["prompts"] == doc["prompts"]
        assert main(["predict", str(cli), str(files[0])]) == 0
        assert str(files[0]) in capsys.readouterr().out


@pytest.mark.slow
@pytest.mark.models
def test_siglip2_image_side_runs_through_the_runtime(random_checkpoint):
    """SigLIP2's tokenizer comes from the Hub, so offline only its image side is tested (all a robot's predict
    needs): the real ViT-B-16-SigLIP2 (random weights, the webli preprocessing) loaded through the checkpoint path,
    and a recognizer's predict on it gives the mean over copies of v·d with v open_clip's own image embedding of
    the same copies. Its text side is a clear MissingWeightsError (test above), never a network wait."""
    import open_clip
    import torch

    from studio.models import MissingWeightsError
    from studio.prompts import Prompt
    from studio.runtime import Recognizer
    from studio.runtime.predict import copies_for
    from studio.tuning import freeze

    arch = "ViT-B-16-SigLIP2"
    path = random_checkpoint(arch)
    scorer = models.create_scorer(_random_spec(arch), device="cpu")
    c = scorer.preprocess_contract()
    assert (c["height"], c["width"], c["mean"], c["std"]) == (224, 224, [0.5] * 3, [0.5] * 3)
    dim = 768
    direction = np.random.default_rng(1).normal(size=(1, dim))
    direction /= np.linalg.norm(direction)
    doc = freeze.build(
        kind="itr",
        prompts=[Prompt("a photo", 1, None)],
        weights=[1.0],
        states=("open", "closed"),
        spec=scorer.spec,
        weights_sha256=scorer.weights_sha256,
        preprocess=c,
        card=freeze.model_card(spec=scorer.spec, setting="all", random_weights=True),
        text_embeddings=direction,
        n_rand=2,
    )
    with pytest.warns(UserWarning, match="random weights"):
        recognizer = Recognizer.from_document(doc, scorer=scorer)
    frames = [_frame(i, i % 2 == 0) for i in range(2)]
    got = recognizer.scores(frames)
    plain = open_clip.create_model(arch, pretrained=str(path)).eval()
    copies = [x for cs in copies_for(frames, 2, recognizer.max_shift) for x in cs]
    with torch.inference_mode():
        ref = plain.encode_image(scorer.preprocess.batch(copies))
    ref = (ref / ref.norm(dim=-1, keepdim=True)).numpy().reshape(2, 2, dim)
    np.testing.assert_allclose(got, (ref @ direction[0]).mean(axis=1), atol=1e-4)
    with pytest.raises(MissingWeightsError, match="tokenizer of open_clip ViT-B-16-SigLIP2"):
        scorer.embed_texts(["an open door"])


def test_the_model_tab_shows_the_cost():
    from studio.app.model_panel import _cost

    assert _cost("openclip:MobileCLIP2-S0/dfndr2b").startswith("11.4 M params")
    assert _cost("openclip-random:PE-Core-B-16/meta").startswith("93.7 M params")
    assert _cost("tiny:itr") == "–"
