"""Scoring, live GA tuning, results and export in the browser, on a tiny project with tiny:itr (random weights: the
figures mean nothing; the test checks that what the page shows is what the modules compute).

One test walks the whole path, because every step needs the one before: score (the progress bar finishes; a
second press finds everything cached), a `fast` run (its whole history at once), a `deap` run watched through at
least three states of the weight bars in two tabs and stopped, then the Results table and the export — downloaded
by the browser, loaded by studio.runtime, and checked against the run's best weights and the table.
"""

from __future__ import annotations

import json
import time

import pytest

from studio.project import load_project

pytestmark = pytest.mark.browser

DEAP_GENERATIONS = 100_000
DEAP_POPULATION = 40

WEIGHTS_JS = """() => {
  const el = [...document.querySelectorAll('.studio-weights')].find(e => e.offsetParent !== null)
    || document.querySelector('.studio-weights');
  return el ? [el.dataset.generation, el.dataset.weights || ''] : null;
}"""
UPLOT_LENGTHS_JS = """() => Object.values((window.__viserTestpoints || {}).uplots || {})
  .map(u => u.chart.data[0].length)"""


def weights_shown(ui) -> tuple[int, list[float]]:
    gen, data = ui.page.evaluate(WEIGHTS_JS)
    return int(gen), [float(v) for v in data.split(",")] if data else []


def progress_value(ui) -> float:
    bar = ui.visible(ui.page.get_by_role("progressbar"))
    return float(bar.get_attribute("aria-valuenow"))


def label_on_disk(root, file: str) -> str | None:
    entries = json.loads((root / "labels.json").read_text())["images"]
    return next(e["label"] for e in entries if e["file"] == file)


def table_row(ui, starts: str) -> list[str]:
    row = ui.visible(ui.page.locator("tr", has_text=starts))
    return [c.strip() for c in row.locator("td").all_inner_texts()]


def test_score_tune_watch_stop_results_export(make_project, start_server, open_studio, helpers, tmp_path):
    from studio.models import create_scorer
    from studio.runtime import Recognizer
    from studio.tuning.pipeline import collect
    from studio.tuning.runs import latest_run

    project = make_project(images=8)  # img0..7, open / closed alternately
    for f in ("img6.png", "img7.png"):
        project.set_split(f, "eval")
    project.settings["pinned_splits"] = [
        "img6.png",
        "img7.png",
    ]  # chosen by hand: a new label keeps them there
    project.save()
    server = start_server(project.root)
    a, b = open_studio(server), open_studio(server)

    # --- scoring: the bar finishes; the second press costs nothing ---------------------------------------------
    a.tab("Scores")
    a.button("Compute missing scores").click()
    a.see("Scoring with tiny:itr: done", timeout=90_000)
    assert progress_value(a) == 100.0
    a.see("8 images × 20 ITR prompts")
    a.shot("scored")
    a.button("Compute missing scores").click()
    a.see("Everything was in the cache")

    # --- a fast run: the whole history at once ----------------------------------------------------------------
    a.tab("Tuning")
    a.button("Run the GA").click()
    a.see("Run finished and saved")
    gen, fast_weights = weights_shown(a)
    assert gen == 1000 and len(fast_weights) == 20
    assert 1001 in a.page.evaluate(UPLOT_LENGTHS_JS), "the curve holds all 1001 generations"
    fast_run = latest_run(load_project(project.root), "tiny:itr")
    assert fast_run.engine == "fast" and fast_run.generations_run == 1000
    assert fast_weights == pytest.approx(fast_run.weights["opt"], abs=1e-6)
    a.shot("fast-run")

    # --- a deap run, watched in two tabs, then stopped --------------------------------------------------------
    b.tab("Tuning")
    a.choose("Engine", "deap")
    # Far more generations than the test needs: on a loaded machine a 1000-generation run could finish while the
    # other tab labels, leaving Stop disabled (CI on 2997f69). This run only ends when Stop is pressed.
    generations = a.field("Generations")
    generations.fill(str(DEAP_GENERATIONS))
    generations.press("Tab")
    population = a.field(
        "Population"
    )  # a small one: the GA's CPU would slow the rest of the test to no purpose
    population.fill(str(DEAP_POPULATION))
    population.press("Tab")
    a.button("Run the GA").click()
    a.see(f"/ {DEAP_GENERATIONS} ·")  # the live line: generation g / 100000
    states_a, gens_b = set(), set()
    deadline = time.monotonic() + 90
    while len(states_a) < 4 and time.monotonic() < deadline:  # the fast run's final bars + 3 of this run
        gen, w = weights_shown(a)
        if gen < 1000 or states_a:
            states_a.add(tuple(w))
        gens_b.add(weights_shown(b)[0])
        time.sleep(0.1)
    states_a.discard(tuple(fast_weights))
    assert len(states_a) >= 3, f"saw {len(states_a)} states of the weight bars while the deap GA ran"
    assert len(gens_b - {1000}) >= 2, "the second tab follows the run too"
    a.shot("deap-running")
    # The data the GA runs on, read before the other tab's labels below: a new label rebalances D_opt (N per
    # state), so label-and-back may leave other images in other splits than the run saw.
    data = collect(load_project(project.root), create_scorer("tiny:itr"))
    # The app stays usable while the GA runs: the other tab labels an image (and back), both saved at once.
    b.tab("Images")
    for label, on_disk in (("open", "positive"), ("closed", "negative")):
        b.click_in_card("img5.png", label)
        helpers.wait_until(lambda want=on_disk: label_on_disk(project.root, "img5.png") == want, what=label)
    assert weights_shown(a)[0] < DEAP_GENERATIONS and a.button("Run the GA").is_disabled(), (
        "the GA is still running"
    )
    b.tab("Tuning")
    a.button("Stop (keep the best so far)").click()
    for ui in (a, b):
        ui.see("Run stopped early")
    gen_a, shown_a = weights_shown(a)
    assert weights_shown(b) == (gen_a, shown_a), "both tabs show the same run"
    b.shot("second-tab-stopped")

    run = helpers.wait_until(
        lambda: (r := latest_run(load_project(project.root), "tiny:itr")) and r.engine == "deap" and r,
        what="the deap run on disk",
    )
    assert run.stopped and run.generations_run == gen_a < DEAP_GENERATIONS
    assert shown_a == pytest.approx(run.weights["opt"], abs=1e-6)
    best_of_history = max(best for _, best, _ in run.history)
    assert float(data.opt.fitness(run.weights["opt"][None])[0]) == pytest.approx(best_of_history, abs=1e-9)

    # --- results: the table for this run, the images it gets wrong, the weights ------------------------------
    a.tab("Results")
    a.see(run.path.name, timeout=60_000)
    a.see("RANDOM weights")
    a.see("OPT — wrong or unsure:")
    a.shot("results")
    tiles = a.page.locator("[data-studio-tile]").filter(visible=True)
    if tiles.count():  # a wrong (or unsure) image opens in the Label tab, which is shown
        file = tiles.first.get_attribute("data-studio-tile")
        tiles.first.click()
        a.visible(a.page.get_by_text(f"{file} · image")).wait_for()
        assert a.page.get_by_role("tab", name="Label", exact=True).get_attribute("aria-selected") == "true"

    # --- export: download, validate with the runtime, compare with the table ----------------------------------
    a.tab("Export")
    # the run picker's default is the best finished run (issue 31): the fast one, not the stopped deap run
    a.see(f"Exports the best finished run of tiny:itr, {fast_run.path.name}")
    with a.page.expect_download(timeout=60_000) as download:
        a.button("Export and download").click()
    path = tmp_path / download.value.suggested_filename
    download.value.save_as(path)
    assert path.name == "proj-tiny-itr-opt.json"
    kept = project.root / "exports" / path.name
    assert kept.read_bytes() == path.read_bytes(), "the copy under exports/ is the downloaded file"
    doc = json.loads(path.read_text())
    assert [p["weight"] for p in doc["prompts"]] == pytest.approx(fast_run.weights["opt"], abs=0)
    assert doc["model_card"]["random_weights"] is True
    recognizer = Recognizer.load(path)
    a.tab("Results")
    for split, problem, ids, row in (
        ("opt", data.opt, data.opt_ids, "D_opt (6 images, tuned on)"),
        ("eval", data.eval, data.eval_ids, "D_eval (2 images)"),
    ):
        got = [p.label for p in recognizer.predict_batch([project.images_dir / i for i in ids])]
        exported = problem.predict(fast_run.weights["opt"])[0].tolist()
        # the robot says what tuning counted, except where its abstention band makes it unsure (label 0)
        assert all(g in (0, b) for g, b in zip(got, exported, strict=True)), (got, exported)
        before_band = problem.predict(run.weights["opt"])[0].tolist()  # Results shows the latest run
        acc = sum(b == y for b, y in zip(before_band, problem.labels, strict=True)) / len(ids)
        cells = table_row(a, row)
        assert cells[1] == f"{100 * acc:.1f}", (split, cells)  # the OPT column of the Results table
    a.tab("Export")
    a.see("Kept in")
    a.shot("exported")
