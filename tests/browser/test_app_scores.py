"""The Scores tab in the browser: the heatmap is a real plot whose hover names the image and the prompt."""

from __future__ import annotations

import re

import pytest

pytestmark = pytest.mark.browser


def test_the_heatmaps_hover_names_image_and_prompt(make_project, start_server, open_studio):
    project = make_project(images=4)
    server = start_server(project.root)
    ui = open_studio(server)
    ui.tab("Scores")
    ui.button("Compute missing scores").click()
    plot = ui.visible(ui.page.locator(".js-plotly-plot"))
    plot.wait_for(timeout=120_000)
    assert not ui.button("Compute missing scores").is_disabled()  # usable as soon as the plot is there
    ui.visible(ui.page.locator(".colorbar")).wait_for()  # a colour bar
    assert plot.bounding_box()["height"] <= ui.page.viewport_size["height"], "the heatmap fits one screen"
    ui.see("prompt (column number; hover for its text)")  # the axes are titled
    hover = ui.visible(ui.page.locator(".hoverlayer .hovertext"))
    for attempt in range(
        6
    ):  # plotly may still be laying the plot out: move onto the first row until it answers
        box = ui.visible(plot.locator(".nsewdrag")).bounding_box()
        ui.page.mouse.move(box["x"] + 5, box["y"] + 5)
        ui.page.mouse.move(box["x"] + box["width"] * 0.1, box["y"] + box["height"] * 0.1, steps=5)
        try:
            hover.wait_for(timeout=5_000)
            break
        except Exception:
            if attempt == 5:
                raise
    text = hover.text_content()  # an SVG group: its text, line by line
    assert "image img0.png (open)" in text, text
    m = re.search(r"prompt #(\d+): (.*?)score ", text)
    assert m and m.group(2) == project.prompts("itr")[int(m.group(1)) - 1].text, (
        text
    )  # the prompt, by its text
    ui.shot("heatmap-hover")
