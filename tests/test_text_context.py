"""A prompt longer than the model's text context is refused with a clear error, never silently truncated.

Beyond the context (tiny:itr's open_clip tokenizer: 32 tokens; tiny:vqa's BLIP question encoder: 32 positions)
two prompts differing only at their ends would score the same (ITR) or the model would fail inside (BLIP), and
the GA's weights on them would mean nothing. Scoring refuses before anything is cached; the runtime refuses a VQA
recognizer whose questions its model cannot read whole.
"""

from __future__ import annotations

import pytest

from studio.imageio import encode_png
from studio.models import PromptTooLongError, check_text_context
from studio.prompts import Prompt
from studio.scoring.cache import FORMAT_KEY, open_cache
from studio.scoring.scores import compute_scores
from tests import fixtures_models
from tests.fixtures_models import random_images

tiny_itr = fixtures_models.tiny_itr
tiny_vqa = fixtures_models.tiny_vqa

CONTEXT = 32  # both tiny models (studio.models.tiny: text_cfg.context_length, max_position_embeddings)


def itr_template(pad: int) -> str:
    return "a [open, closed] door" + " door" * pad


def vqa_template(pad: int) -> str:
    return "is the door" + " door" * pad + " [open, closed] ?"


# ITR: <sot> a open door (door × pad) <eot> = pad + 5 tokens; VQA: [CLS] is the door (door × pad) open ? [SEP]
ITR_AT_LIMIT, VQA_AT_LIMIT = CONTEXT - 5, CONTEXT - 7


def _images(tmp_path):
    out = []
    for i, rgb in enumerate(random_images(2, seed=3)):
        path = tmp_path / f"img{i}.png"
        path.write_bytes(encode_png(rgb))
        out.append((path.name, path))
    return out


def test_the_tiny_scorers_know_their_context_and_count_tokens_as_the_model_reads_them(tiny_itr, tiny_vqa):
    assert tiny_itr.text_context == CONTEXT and tiny_vqa.text_context == CONTEXT
    assert tiny_itr.text_tokens(["a open door" + " door" * ITR_AT_LIMIT, "a open door"]) == [CONTEXT, 5]
    question = "is the door" + " door" * VQA_AT_LIMIT + " open ?"
    assert tiny_vqa.text_tokens([question, "is the door open ?"]) == [CONTEXT, 7]
    # the ITR count is what the tokenizer would truncate: one more token is cut off, the end lost
    tok = tiny_itr.tokenizer
    long_text = "a open door" + " door" * (ITR_AT_LIMIT + 1)
    assert tiny_itr.text_tokens([long_text]) == [CONTEXT + 1]
    assert tok([long_text]).shape[1] == CONTEXT


@pytest.mark.parametrize(
    ("arch", "context"), [("ViT-B-32", 77), ("MobileCLIP2-S0", 77), ("PE-Core-B-16", 32)]
)
def test_real_open_clip_architectures_report_their_tokenizers_context(tiny_itr, arch, context):
    """The limit is read from the architecture's own tokenizer (bundled, no weights needed): PE-Core reads 32."""
    import dataclasses

    scorer = dataclasses.replace(tiny_itr, spec=f"openclip:{arch}/x", backend_info={"arch": arch})
    assert scorer.text_context == context
    assert scorer.text_tokens(["a photo of an open door"]) == [8]  # 6 BPE tokens, <sot> and <eot>


def test_scoring_refuses_a_prompt_beyond_the_context_and_caches_nothing(tiny_itr, tmp_path):
    from studio.prompts import expand

    prompts = expand([itr_template(ITR_AT_LIMIT + 1), "a [open, closed] window"])
    with open_cache(tmp_path / "c") as store:
        with pytest.raises(PromptTooLongError) as info:
            compute_scores(tiny_itr, _images(tmp_path), prompts, store, n_rand=2)
        assert [k for k in store.iterkeys() if k != FORMAT_KEY] == []  # not even the images' content hashes
    msg = str(info.value)
    assert "2 prompts are longer than the text context of model 'tiny:itr' (32 tokens" in msg
    assert "is 33 tokens" in msg and "'a open door door" in msg and "Shorten the template" in msg
    assert "window" not in msg  # only the prompts beyond the limit are named
    # a folder that did not exist is not even created
    with pytest.raises(PromptTooLongError):
        compute_scores(tiny_itr, _images(tmp_path), prompts, tmp_path / "fresh", n_rand=2)
    assert not (tmp_path / "fresh").exists()


def test_a_prompt_just_at_the_limit_scores(tiny_itr, tiny_vqa, tmp_path):
    from studio.prompts import expand

    itr = compute_scores(tiny_itr, _images(tmp_path), expand([itr_template(ITR_AT_LIMIT)]), tmp_path / "c", 2)
    assert itr.b.shape == (2, 2)
    vqa = compute_scores(tiny_vqa, _images(tmp_path), expand([vqa_template(VQA_AT_LIMIT)]), tmp_path / "c", 2)
    assert vqa.s.shape == (2, 2)


def test_vqa_scoring_refuses_a_question_beyond_the_context(tiny_vqa, tmp_path):
    from studio.prompts import expand

    with pytest.raises(
        PromptTooLongError, match=r"2 questions are longer .* 'tiny:vqa' \(32 tokens.* is 33 tokens"
    ):
        compute_scores(
            tiny_vqa, _images(tmp_path), expand([vqa_template(VQA_AT_LIMIT + 1)]), tmp_path / "c", 2
        )
    assert not (tmp_path / "c").exists()


def test_a_scorer_without_a_limit_is_never_refused():
    class NoLimit:  # a runtime scorer of someone else's: no text_context at all
        spec = "mine"

    check_text_context(NoLimit(), ["word " * 10_000])


# ---------------------------------------------------------------------------------------------- CLI


def _project(tmp_path, model: str, template: str):
    from studio.project import create_project, load_project

    folder = tmp_path / "photos"
    for state, seed in (("open", 1), ("closed", 2)):
        (folder / state).mkdir(parents=True)
        rgb = random_images(1, seed=seed)[0]
        (folder / state / f"{state}.png").write_bytes(encode_png(rgb))
    project = create_project(
        tmp_path / "proj", template="room", images_from=folder, opt_per_state=1, model=model
    )
    return _set_templates(load_project(project.root), model, template)


def _set_templates(project, model: str, template: str):
    if model == "tiny:vqa":
        project.vqa_templates, project.extra_vqa = [template], []
    else:
        project.itr_templates, project.extra_itr = [template], []
    project.save()
    return project


@pytest.mark.parametrize(
    ("model", "template", "at_limit"),
    [
        ("tiny:itr", itr_template, ITR_AT_LIMIT),
        ("tiny:vqa", vqa_template, VQA_AT_LIMIT),
    ],
)
def test_studio_score_refuses_a_too_long_prompt_then_scores_it_shortened(
    model, template, at_limit, tmp_path, capsys
):
    from studio.cli import main
    from studio.project import load_project

    project = _project(tmp_path, model, template(at_limit + 1))
    cache = tmp_path / "cache"
    argv = ["score", str(project.root), "--model", model, "--cache", str(cache), "--no-progress"]
    assert main(argv) == 2
    out, err = capsys.readouterr()
    assert err.startswith("studio: error: 2 ") and "Traceback" not in err
    assert f"'{model}' (32 tokens" in err and "is 33 tokens" in err and "Shorten the template" in err
    assert not cache.exists()  # nothing cached for a refused run

    _set_templates(load_project(project.root), model, template(at_limit))
    assert main(argv) == 0
    out, err = capsys.readouterr()
    assert f"2 {model[5:].upper()} prompts with {model}" in out


# ---------------------------------------------------------------------------------------------- app and runtime


def test_the_app_shows_the_refusal_as_a_user_error(tmp_path):
    from studio.app.jobs import Job
    from studio.app.model_work import score_project
    from studio.app.server import USER_ERRORS

    assert issubclass(PromptTooLongError, USER_ERRORS)  # the app's red "Not done" path, never a traceback
    project = _project(tmp_path, "tiny:itr", itr_template(ITR_AT_LIMIT + 1))
    job = Job("scores", "Scoring", lambda job: score_project(job, project, "tiny:itr")).start()
    assert job.wait(120)
    assert job.status.state == "failed"
    assert job.status.error.startswith("2 prompts are longer than the text context of model 'tiny:itr'")


def test_the_runtime_refuses_a_vqa_recognizer_whose_questions_its_model_cannot_read(tiny_vqa):
    from studio import runtime
    from studio.recognizer.format import RecognizerError
    from studio.tuning import freeze

    def doc(pad: int) -> dict:
        prompts = [
            Prompt("is the door" + " door" * pad + " open ?", 1, None),
            Prompt("is it closed ?", -1, None),
        ]
        return freeze.build(
            kind="vqa",
            prompts=prompts,
            weights=[1.0, 0.5],
            states=("open", "closed"),
            spec=tiny_vqa.spec,
            weights_sha256=tiny_vqa.weights_sha256,
            preprocess=tiny_vqa.preprocess_contract(),
            card=freeze.model_card(spec=tiny_vqa.spec, setting="opt", project="door"),
            n_rand=1,
        )

    with pytest.warns(runtime.RandomWeightsWarning):  # tiny:vqa's, said by the runtime: loaded, not refused
        runtime.Recognizer.from_document(doc(VQA_AT_LIMIT), scorer=tiny_vqa)
    with pytest.raises(RecognizerError, match=r"1 question is longer .* is 33 tokens.*re-tune with shorter"):
        runtime.Recognizer.from_document(doc(VQA_AT_LIMIT + 1), scorer=tiny_vqa)


def test_token_counts_are_remembered_per_loaded_model(tiny_itr):
    """The app re-scores from the cache on every label click: known texts are not tokenized again."""
    import dataclasses

    scorer = dataclasses.replace(tiny_itr)  # a fresh instance: nothing remembered yet
    asked: list[list[str]] = []
    count = scorer.text_tokens
    scorer.text_tokens = lambda texts: asked.append(list(texts)) or count(texts)
    check_text_context(scorer, ["an open door", "a closed door"])
    check_text_context(scorer, ["a closed door", "an open door", "a door"])
    assert asked == [["an open door", "a closed door"], ["a door"]]
    with pytest.raises(PromptTooLongError):  # a remembered count still refuses
        check_text_context(scorer, ["a closed door", "door " * 40])
    with pytest.raises(PromptTooLongError):
        check_text_context(scorer, ["door " * 40])
    assert asked[2:] == [["door " * 40]]  # counted once, then remembered
    assert len(asked) == 3
