"""Issue 31 §7 in the browser: the Results table's headers line up with their numbers — each number column's
head sits over its cells (right-aligned, the right edges equal) and the row labels' head over the labels."""

from __future__ import annotations

import pytest

pytestmark = pytest.mark.browser

#: Each table's cells as [column][row] bounding boxes (header row first), read in the page.
BOXES_JS = """() => [...document.querySelectorAll('table')].filter((t) => t.offsetParent)
  .filter((t) => t.innerText.includes('OPT') && t.innerText.includes('ALL')).map((t) => {
    const rows = [...t.rows].map((r) => [...r.cells].map((c) => {
      const range = document.createRange(); range.selectNodeContents(c);
      const text = range.getBoundingClientRect(), box = c.getBoundingClientRect();
      return {text: c.innerText.trim(), left: text.left, right: text.right, cl: box.left, cr: box.right};
    }));
    return rows[0].map((_, j) => rows.map((r) => r[j]));
  })"""


def _tune(project) -> None:
    from studio.app import model_work as mw
    from studio.app.jobs import Job
    from studio.app.tuning_live import LiveRun
    from studio.tuning.ga import GASettings

    live = LiveRun(project.root, "tiny:itr", "fast", 0, 8, 3)
    mw.run_ga(
        Job("t", "tuning", lambda j: None),
        project,
        "tiny:itr",
        engine="fast",
        settings=GASettings(population=8, generations=3),
        seed=0,
        live=live,
    )


def test_the_results_tables_heads_line_up_with_their_numbers(make_project, start_server, open_studio):
    project = make_project(images=8)
    for f in ("img6.png", "img7.png"):
        project.set_split(f, "eval")
    project.save()
    _tune(project)
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Results")
    ui.see("Latest run of", timeout=60_000)
    ui.page.wait_for_function(f"() => ({BOXES_JS})().length >= 2")
    tables = [t for t in ui.page.evaluate(BOXES_JS) if t[0][0]["text"] in ("accuracy %", "objective E")]
    assert len(tables) == 2, "the accuracy table and the objective table"
    for columns in tables:
        assert len(columns) >= 4, columns
        heads = [c[0]["text"] for c in columns]
        assert heads[1:4] == ["OPT", "ONE", "ALL"], heads
        lefts = []
        for j, cells in enumerate(columns):
            head, body = cells[0], cells[1:]
            for cell in body:  # every cell lies in its head's column
                assert cell["cl"] == pytest.approx(head["cl"], abs=1) and cell["cr"] == pytest.approx(
                    head["cr"], abs=1
                )
                if j == 0:  # the row labels: left-aligned under their head
                    assert cell["left"] == pytest.approx(head["left"], abs=2), (head, cell)
                else:  # the numbers: right-aligned, their right edge on the head's
                    assert cell["right"] == pytest.approx(head["right"], abs=2), (head, cell)
            lefts.append(head["cl"])
        assert lefts == sorted(lefts) and len(set(lefts)) == len(lefts), lefts
    ui.shot("results-table")
