"""Tuning runs: saved atomically per model, the latest one found, bad files refused with the field named."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from studio.bench.ga import planted_itr
from studio.prompts import Prompt
from studio.tuning.ga import GASettings, all_weights, one_weights, optimise
from studio.tuning.runs import (
    RunError,
    TuningRun,
    latest_run,
    list_runs,
    load_run,
    model_slug,
    runs_dir,
    save_run,
)


def make_run(model: str = "openclip:ViT-B-32/openai", seed: int = 0) -> TuningRun:
    planted = planted_itr(n_opt=6, n_eval=4, n_pairs=4, n_informative=1, n_misleading=1, seed=seed)
    p = planted.opt
    r = optimise(p, "fast", GASettings(population=10, generations=5), seed=seed)
    weights = {"opt": r.best_weights, "one": one_weights(p), "all": all_weights(p)}
    prompts = [Prompt(f"prompt {i}", int(p.polarity[i]), int(p.pairs[i])) for i in range(p.n_prompts)]
    prompts[-1] = Prompt("an extra without a pair", 1, None)
    acc = {s: {"opt": p.accuracy(w), "eval": planted.eval.accuracy(w)} for s, w in weights.items()}
    obj = {s: {"opt": float(p.fitness(w[None])[0]), "eval": None} for s, w in weights.items()}
    return TuningRun(
        model_spec=model,
        kind="itr",
        weights_sha256="ab" * 32,
        prompts=prompts,
        weights=weights,
        ga=r.settings,
        engine="fast",
        seed=seed,
        history=r.history,
        opt_ids=[f"o{i}.jpg" for i in range(6)],
        eval_ids=[f"e{i}.jpg" for i in range(4)],
        opt_labels=[int(v) for v in p.labels],
        eval_labels=[int(v) for v in planted.eval.labels],
        accuracies=acc,
        objectives=obj,
        project="room",
        generations_run=r.generations_run,
        seconds=r.seconds,
    )


def test_save_and_load_round_trip(tmp_path):
    run = make_run()
    path = save_run(tmp_path, run)
    assert path.parent == tmp_path / "runs" / "openclip-ViT-B-32-openai"
    assert run.path == path and run.created
    assert [p.name for p in path.parent.iterdir()] == [path.name]  # no temporary file left behind
    back = load_run(path)
    for key in (
        "model_spec",
        "kind",
        "weights_sha256",
        "prompts",
        "ga",
        "engine",
        "seed",
        "opt_ids",
        "eval_labels",
    ):
        assert getattr(back, key) == getattr(run, key), key
    for s in ("opt", "one", "all"):
        np.testing.assert_array_equal(back.weights[s], run.weights[s])  # floats survive JSON bit for bit
    assert back.history == run.history
    assert back.accuracies == run.accuracies
    assert back.prompts[-1].pair is None


def test_latest_run_is_the_newest_of_that_model(tmp_path):
    assert latest_run(tmp_path, "openclip:ViT-B-32/openai") is None
    first = make_run(seed=1)
    save_run(tmp_path, first)
    time.sleep(0.002)
    second = make_run(seed=2)
    save_run(tmp_path, second)
    save_run(tmp_path, make_run(model="tiny:itr", seed=3))
    got = latest_run(tmp_path, "openclip:ViT-B-32/openai")
    assert got.seed == 2 and got.path == second.path
    assert latest_run(tmp_path, "tiny:itr").seed == 3
    assert len(list_runs(tmp_path, "openclip:ViT-B-32/openai")) == 2
    # Two specs with the same folder name do not pass for each other.
    assert model_slug("openclip:ViT-B-32/openai") == model_slug("openclip:ViT-B-32:openai")
    assert latest_run(tmp_path, "openclip:ViT-B-32:openai") is None


def test_non_finite_history_is_stored_as_null(tmp_path):
    run = make_run()
    run.history = [(0, -math.inf, math.nan), (1, 3.5, 2.0)]
    path = save_run(tmp_path, run)
    assert json.loads(path.read_text())["history"][0] == [0, None, None]
    back = load_run(path)
    assert back.history[0][1] == -math.inf and math.isnan(back.history[0][2])


def _corrupt(tmp_path, change):
    path = save_run(tmp_path, make_run())
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize(
    "change, message",
    [
        (lambda d: d.pop("engine"), "missing field 'engine'"),
        (lambda d: d.update(seed="0"), "field 'seed' must be an integer, not str"),
        (lambda d: d.update(version=99), "run version 99"),
        (lambda d: d.update(format="other"), "not a tuning run"),
        (lambda d: d["weights"]["opt"].pop(), "weights.opt must hold 8 numbers"),
        (lambda d: d["weights"].update(all=[2.0] * 8), "weights.all must lie in \\[0, 1\\]"),
        (lambda d: d["prompts"][0].update(polarity=0), "prompts\\[0\\]: polarity must be \\+1 or -1"),
        (lambda d: d["ga"].update(population=1), "field 'ga': GA population"),
        (lambda d: d["images"]["opt"]["labels"].pop(), "images.opt.labels must hold one"),
        (lambda d: d.update(random_weights="no"), "field 'random_weights' must be a boolean"),
    ],
)
def test_bad_run_files_are_refused_naming_the_field(tmp_path, change, message):
    path = _corrupt(tmp_path, change)
    with pytest.raises(RunError, match=message) as err:
        load_run(path)
    assert str(path) in str(err.value)


def test_unreadable_newest_run_is_an_error_not_a_silent_fallback(tmp_path):
    save_run(tmp_path, make_run(seed=1))
    time.sleep(0.002)
    bad = runs_dir(tmp_path, "openclip:ViT-B-32/openai") / "29991231T000000.000000Z.json"
    bad.write_text("{not json")
    with pytest.raises(RunError, match="not valid JSON"):
        latest_run(tmp_path, "openclip:ViT-B-32/openai")
    assert bad.read_text() == "{not json"  # nothing is deleted or rewritten


def test_eval_notes_d_eval_images_the_run_was_tuned_on():
    """Moving a D_opt image to D_eval after tuning must not pass silently: OPT saw it, so D_eval is not held out."""
    from studio.scoring.scores import ITRScores
    from studio.tuning.pipeline import TuningData, check_run_matches

    run = make_run()
    planted = planted_itr(n_opt=6, n_eval=4, n_pairs=4, n_informative=1, n_misleading=1, seed=0)

    def data(opt_ids: list[str], eval_ids: list[str]) -> TuningData:
        scores = ITRScores(run.prompts, opt_ids + eval_ids, np.zeros((10, 8)), np.zeros((10, 5, 4)))
        return TuningData("itr", scores, planted.opt, planted.eval, opt_ids, eval_ids)

    assert check_run_matches(run, data(run.opt_ids, run.eval_ids)) == []
    moved = data(run.opt_ids[1:], [run.opt_ids[0], *run.eval_ids])
    notes = check_run_matches(run, moved)
    assert any("1 D_eval image(s) were in D_opt when the run was tuned (o0.jpg)" in n for n in notes), notes
    assert any("not held out" in n for n in notes)


def test_a_run_saved_in_the_same_microsecond_is_still_the_latest(tmp_path, monkeypatch):
    import studio.tuning.runs

    # A clock that stands still: both runs get the same stamp.
    monkeypatch.setattr(studio.tuning.runs, "utc_stamp", lambda: "20250101T120000.000000Z")
    first, second = make_run(seed=1), make_run(seed=2)
    save_run(tmp_path, first)
    save_run(tmp_path, second)
    assert second.path.name == "20250101T120000.000000Z-1.json"
    assert list_runs(tmp_path, second.model_spec) == [first.path, second.path]
    assert latest_run(tmp_path, second.model_spec).seed == 2
