"""D_opt balanced by default, in the browser (issue 31): the Images tab's Auto split button beside the grid, and a
label key that keeps D_opt at N per state (studio.app.balance; the rules are tested without a browser in
tests/test_balance.py)."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import pytest

pytestmark = pytest.mark.browser


def opt_counts(root: Path) -> Counter:
    data = json.loads((root / "labels.json").read_text())
    return Counter((e["split"], e["label"]) for e in data["images"] if e["label"] is not None)


def test_auto_split_beside_the_grid_and_a_label_key_keep_n_per_state(
    make_project, start_server, open_studio, helpers
):
    project = make_project(images=14)  # 7 open, 7 closed, all in D_opt
    project.settings["opt_per_state"] = 3
    project.save()
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Images")
    ui.button("Auto split: N per state to D_opt, the rest to D_eval").click()
    want = Counter(
        {("opt", "positive"): 3, ("opt", "negative"): 3, ("eval", "positive"): 4, ("eval", "negative"): 4}
    )
    helpers.wait_until(lambda: opt_counts(project.root) == want, what="the auto split on disk")
    ui.see("3 per state in D_opt")
    ui.tab("Label")
    # the page gets the focus by a click on the image's line: a fixed spot of the window (once (1200, 900)) lands on
    # whichever button the layout puts there (the first-steps line above pushed "open [1]" under it)
    ui.see("image 1 of 14").click()
    ui.page.keyboard.press("2")  # img0, open, turns closed: D_opt still holds 3 of each
    want = Counter(
        {("opt", "positive"): 3, ("opt", "negative"): 3, ("eval", "positive"): 3, ("eval", "negative"): 5}
    )
    try:
        helpers.wait_until(
            lambda: opt_counts(project.root) == want, what="D_opt balanced after the label key"
        )
    except AssertionError as err:
        raise AssertionError(f"{err}; on disk: {opt_counts(project.root)}") from None
    ui.shot("balanced")
