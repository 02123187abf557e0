"""Issue 23 §4 in the browser: one image in images/ whose name is not UTF-8 no longer closes every tab's connection
(websocket 1011, "Connecting…" for ever); the gallery, the Label tab and the Results tab keep working, and the
left-out file is named with its bytes escaped."""

from __future__ import annotations

import json
import os

import pytest

pytestmark = pytest.mark.browser


def test_a_name_that_is_not_utf8_is_named_and_the_app_keeps_working(
    make_project, start_server, open_studio, helpers
):
    project = make_project(images=3)
    with open(os.fsencode(project.images_dir) + b"/caf\xe9.png", "wb") as fh:
        fh.write(helpers.png(77))
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Images")
    for i in range(3):
        ui.card(f"img{i}.png")
    ui.see("left out when the project was opened")
    ui.see("the file name is not UTF-8")
    assert "caf\\xe9.png" in ui.page.locator("body").inner_text()

    ui.tab("Label")
    # the page gets the focus by a click on the image's line: a fixed spot of the window (once (1200, 900)) lands on
    # whichever button the layout puts there (the first-steps line above pushed "open [1]" under it)
    ui.see("image 1 of 3").click()
    ui.page.keyboard.press("2")  # image 1 (labelled positive by make_project) becomes negative
    helpers.wait_until(
        lambda: json.loads((project.root / "labels.json").read_text())["images"][0]["label"] == "negative",
        what="the label on disk",
    )
    ui.tab("Results")
    ui.see("yet: run the GA in the Tuning tab")
    ui.tab("Images")
    ui.card("img2.png")  # still connected: the page answers after every tab
    assert not ui.page.get_by_text("Connecting").filter(visible=True).count()
    assert not [line for line in server.log if "Traceback" in line], "\n".join(server.log)
